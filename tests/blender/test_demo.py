"""The demo end to end (few frames, its own process, exactly as ``scripts/demo.sh`` runs it), and the
plots on their own."""

import json
import subprocess
import sys

import numpy as np
import pytest

from procedural_legs import demo, plots

REPO = demo.REPO


def _png(path):
    width, height = plots.png_size(path)
    assert path.stat().st_size > 1000
    return width, height


@pytest.fixture(scope="module")
def demo_output(tmp_path_factory):
    output = tmp_path_factory.mktemp("demo")
    done = subprocess.run(
        [sys.executable, "-m", "procedural_legs", "demo", "--output", str(output), "--frames", "60", "--renders", "2"],
        capture_output=True, text=True, timeout=600, cwd=str(REPO),
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return output


def test_demo_writes_the_gait_diagram_and_the_time_plot(demo_output):
    gait = sorted(p.name for p in demo_output.glob("*.png") if "gait" in p.name)
    assert gait == ["climbing_spider_gait.png", "dog_gait.png", "hexapod_gait.png"]
    for name in gait:
        width, height = _png(demo_output / name)
        assert width > 600 and height > 200
    # the dog sample walks, turns and trots (test_dog_sample checks the footfalls): its trot is in the report
    report = json.loads((demo_output / "report.json").read_text())
    first, last = report["dog_trot_frames"]
    assert 300 < first < last and "dog_gait.png" in report["files"]
    width, height = _png(demo_output / "hexapod_over_time.png")
    assert width > 600 and height > 400


def test_demo_renders_frames_and_a_contact_sheet(demo_output):
    frames = sorted(demo_output.glob("hexapod_frame_*.png"))
    assert len(frames) == 2
    for path in frames:
        assert _png(path) == (320, 180)
    width, height = _png(demo_output / "hexapod_frames.png")
    assert width >= 640 and height >= 180
    climbing = sorted(demo_output.glob("climbing_spider_frame_*.png"))  # the climbing spider on the ceiling
    assert len(climbing) == 1 and _png(climbing[0]) == (320, 180)


def test_demo_report_and_baked_blend(demo_output):
    text = (demo_output / "report.txt").read_text()
    for needle in ("foot slide", "penetration", "steps", "margin", "Timings", "Bake"):
        assert needle in text
    report = json.loads((demo_output / "report.json").read_text())
    metrics = report["metrics"]
    assert report["frames"] == [1, 60] and report["legs"] == 6
    assert metrics["slide_max"] < demo.MAX_SLIDE and metrics["penetration_max"] < demo.MAX_PENETRATION
    assert metrics["all_legs_up_frames"] == 0 and metrics["steps_total"] > 0
    assert report["bake"] and report["bake"]["keys"] > 0
    blend = demo_output / "hexapod_walk.blend"
    assert blend.exists() and 0 < blend.stat().st_size < 4 * 1024 * 1024
    assert set(report["files"]) <= {p.name for p in demo_output.iterdir()}


def test_demo_command_line_help_and_bad_arguments():
    done = subprocess.run([sys.executable, "-m", "procedural_legs", "demo", "--help"], capture_output=True,
                          text=True, timeout=120, cwd=str(REPO))
    assert done.returncode == 0 and "--output" in done.stdout and "--frames" in done.stdout
    assert demo.main(["--output", "unused", "--frames", "1"]) == 2
    assert demo.main(["--output", "unused", "--resolution", "big"]) == 2


def test_gait_diagram_and_time_plot_from_arrays(tmp_path):
    frames = np.arange(1, 97)
    phase = np.array([0.0, 0.5, 0.5, 0.0, 0.0, 0.5])
    contacts = ((frames[:, None] / 24.0 + phase) % 1.0) < 0.6
    gait = plots.gait_diagram(contacts, tmp_path / "tripod_gait.png", frames=frames, fps=24,
                              leg_names=[f"L{i}" for i in range(3)] + [f"R{i}" for i in range(3)])
    assert _png(gait)[0] > 600
    stability = np.linspace(-0.02, 0.1, len(frames))
    stability[3] = -np.inf  # no foot down: drawn as a gap, never crashes
    heights = 0.3 + 0.01 * np.sin(frames / 5.0)
    plot = plots.time_plot((~contacts).sum(axis=1), stability, heights, tmp_path / "time.png", frames=frames,
                           legs=6, fps=24, ground_height=np.zeros(len(frames)))
    assert _png(plot)[1] > 400
    sheet = plots.contact_sheet([gait, plot], tmp_path / "sheet.png", labels=["a", "b"])
    assert _png(sheet)[0] > 0


def test_png_size_refuses_other_files(tmp_path):
    path = tmp_path / "not.png"
    path.write_bytes(b"GIF89a" + bytes(30))
    with pytest.raises(ValueError):
        plots.png_size(path)


def test_benchmark_runner_finds_every_benchmark_and_formats_tables():
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import run_all
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    names = [path.stem for path in run_all.benchmarks()]
    assert names and all(name.startswith("bench_") for name in names)
    table = run_all.markdown_table([{"legs": 6, "ms": 0.123456}, {"legs": 60, "ms": 1.5, "note": "x"}])
    assert table.splitlines()[0] == "| legs | ms | note |" and "0.1235" in table
    info = run_all.machine()
    assert info["cores"] >= 1 and info["CPU"] and info["Python"].startswith("3.")
    assert info["bpy"] != "not available"


def test_demo_draws_the_textbook_footfall_patterns(demo_output, tmp_path):
    width, height = _png(demo_output / "footfall_patterns.png")
    assert width > 600 and height > 600
    patterns = {name.split(":")[0]: (names, stance) for name, names, stance in demo.textbook_gaits()}
    assert list(patterns) == ["walk (lateral sequence)", "trot (diagonal pairs)", "pace (lateral pairs)",
                              "rotary gallop", "biped walk"]
    names, walk = patterns["walk (lateral sequence)"]
    assert names == ["left hind", "left fore", "right hind", "right fore"]
    assert walk.sum(axis=1).min() == 3  # one foot up at a time, in the order of the rows
    lifts = [int(np.flatnonzero(~walk[:, leg])[0]) for leg in range(4)]
    assert lifts == sorted(lifts)
    _, trot = patterns["trot (diagonal pairs)"]
    assert (trot[:, 0] == trot[:, 3]).all() and (trot[:, 1] == trot[:, 2]).all() and (trot[:, 0] != trot[:, 1]).all()
    _, pace = patterns["pace (lateral pairs)"]
    assert (pace[:, 0] == pace[:, 1]).all() and (pace[:, 2] == pace[:, 3]).all() and (pace[:, 0] != pace[:, 2]).all()
    _, gallop = patterns["rotary gallop"]
    landings = [int(np.flatnonzero(gallop[:, leg] & ~np.roll(gallop[:, leg], 1))[0]) for leg in range(4)]
    since_hind = np.mod(np.array(landings) - landings[0], len(gallop))  # footfalls round the cycle from left hind
    assert np.argsort(since_hind).tolist() == [0, 2, 3, 1]  # left hind, right hind, right fore, left fore
    _, biped = patterns["biped walk"]
    assert biped.sum(axis=1).min() >= 1 and (biped.sum(axis=1) == 2).any()  # double support, never both up
    assert _png(plots.footfall_patterns(demo.textbook_gaits(), tmp_path / "f.png"))[0] > 600
