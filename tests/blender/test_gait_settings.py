"""The Gait setting (issue 13 item 2): every core gait is in the enum with a tooltip; choosing an animal gait sets
its textbook duty factor; the walk built from the settings lifts the legs with that gait's phases."""

import numpy as np

from procedural_legs.blender import creatures, ops, props, walk_setup
from procedural_legs.core import gait


def test_the_gait_enum_is_the_cores_gaits_with_tooltips():
    assert [item[0] for item in props.GAIT_ITEMS] == list(gait.GAITS)
    assert all(len(item[2]) > 20 for item in props.GAIT_ITEMS)


def test_an_animal_gait_sets_its_duty_and_the_walk_uses_its_phases():
    obj, _legs = creatures.build_creature("QUADRUPED", "Dog")
    ops.detect_legs(obj)
    settings = obj.procedural_legs
    for mode, duty in gait.ANIMAL_DUTY.items():
        if mode == "BIPED_WALK":
            continue
        settings.gait = mode
        assert abs(settings.duty_factor - duty) < 1e-6
        config = walk_setup.Walk(obj).setup.config
        assert config.gait == mode and abs(config.duty_factor - duty) < 1e-6
        np.testing.assert_allclose(config.phase_offsets, gait.default_phase_offsets(mode, config.rest, config.forward))
    settings.gait = "TROT"
    offsets = walk_setup.Walk(obj).setup.config.phase_offsets
    by_name = dict(zip([leg.tip_bone for leg in settings.legs], offsets.tolist(), strict=True))
    assert by_name["foot_front.L"] == by_name["foot_hind.R"] != by_name["foot_front.R"] == by_name["foot_hind.L"]
    settings.gait = "ADAPTIVE"  # the user's duty factor stays
    assert abs(settings.duty_factor - gait.ANIMAL_DUTY["TROT"]) < 1e-6
