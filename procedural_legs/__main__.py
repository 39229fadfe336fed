"""Command line: ``python -m procedural_legs bake FILE.blend [...]`` (needs the ``bpy`` module).

Run ``python -m procedural_legs bake --help`` for the options. From a real Blender (add-on installed):

    blender -b --python-expr "import sys; from bl_ext.user_default.procedural_legs.__main__ import main; \\
        sys.exit(main(['bake', 'walk.blend', '--output', 'walk_baked.blend']))"

or, for the file Blender opened itself, just the operator:

    blender -b walk.blend --python-expr "import bpy; bpy.context.view_layer.objects.active = \\
        bpy.data.objects['Hexapod']; bpy.ops.procedural_legs.bake(); bpy.ops.wm.save_mainfile()"

Exit codes (the worst over all files): 0 every file baked; 1 a bake failed (no legs, a setup problem,
a linked rig, an error in the walk); 2 bad arguments; 3 an input file is missing or unreadable, or an
output would overwrite a file without ``--overwrite``; 4 the named object is missing or not an armature,
or a file has no armature with legs; 5 an output cannot be written (a read-only folder, a path under a file),
found before anything is baked.
"""

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path

OK, BAKE_FAILED, USAGE, FILE_ERROR, NO_RIG, OUTPUT_ERROR = 0, 1, 2, 3, 4, 5

_RANGE = re.compile(r"^\s*(-?\d+)\s*(?:-|:|\.\.)\s*(-?\d+)\s*$")


class CliError(Exception):
    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


def frame_range(text):
    """``'1-250'`` (also ``1:250``, ``1..250``, ``-10--1``) -> (1, 250)."""
    match = _RANGE.match(text)
    if not match:
        raise argparse.ArgumentTypeError(f"expected a frame range like 1-250, not {text!r}")
    start, end = int(match.group(1)), int(match.group(2))
    if end < start:
        raise argparse.ArgumentTypeError(f"empty frame range {text!r}: the end comes before the start")
    return start, end


def build_parser():
    parser = argparse.ArgumentParser(
        prog="python -m procedural_legs",
        description="Procedural Legs from the command line (headless Blender through the bpy module).",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.required = True
    add_bake_parser(commands)
    from . import demo  # the demo subcommand lives with the demo (needs matplotlib only when run)

    demo.add_parser(commands)
    return parser


def add_bake_parser(commands):
    bake = commands.add_parser(
        "bake", help="bake the walk of armatures in .blend files into actions",
        description="Bake the procedural walk of every armature with legs (or --object) in each FILE into a new "
        "action, exactly as the live preview shows it, and save the result. The user's previous action is "
        "kept in the file and can be restored in Blender (Legs > Bake > Restore Previous Action).",
        epilog="Output: by default FILE_baked.blend next to each input. With one input, --output is the file "
        "to write; with several, a folder (created if needed). An input is never overwritten unless "
        "--overwrite is given, nor is any existing output file. Exit codes: 0 all baked, 1 a bake failed, "
        "2 bad arguments, 3 missing/unreadable input or refused overwrite, 4 object missing or no rig with "
        "legs, 5 an output cannot be written (checked before baking). Real Blender: see the module docstring "
        "(python -m pydoc procedural_legs.__main__).",
    )
    bake.add_argument("files", nargs="+", metavar="FILE.blend", help="files to bake")
    bake.add_argument("--object", "-o", dest="object", metavar="NAME",
                      help="the armature to bake (default: every armature with legs in the file)")
    bake.add_argument("--frames", "-f", type=frame_range, metavar="A-B",
                      help="frame range (default: the scene's; negative frames too: --frames -5--1)")
    bake.add_argument("--output", metavar="OUT", help="output .blend (one input) or folder (several)")
    bake.add_argument("--overwrite", action="store_true", help="allow writing over the input or existing outputs")
    keys = bake.add_mutually_exclusive_group()
    keys.add_argument("--step", type=int, metavar="N", help="a key every N frames (default: every frame)")
    keys.add_argument("--reduce", type=float, nargs="?", const=0.001, metavar="METRES",
                      help="as few keys as keep the feet within METRES of the walk (default 0.001)")
    keys.add_argument("--sparse", type=float, nargs="?", const=0.001, metavar="METRES",
                      help="Bezier keys where the motion needs them, feet within METRES of the walk (default 0.001)")
    bake.add_argument("--nla", action="store_true", help="put each bake on an NLA track instead")
    bake.add_argument("--scene", metavar="NAME", help="scene to bake in (default: the file's active scene)")
    bake.add_argument("--quiet", "-q", action="store_true", help="print only errors")
    bake.set_defaults(run=run_bake)
    return bake


def _ensure_registered():
    import bpy

    try:
        bpy.ops.procedural_legs.bake.get_rna_type()
        return
    except (AttributeError, KeyError):
        pass
    from . import register

    register()


def output_paths(files, output, overwrite):
    """(input, output) paths; raises CliError for missing inputs or refused overwrites."""
    inputs = [Path(f) for f in files]
    for path in inputs:
        if not path.is_file():
            raise CliError(FILE_ERROR, f"{path}: no such file")
    if output is None:
        outputs = [path.with_name(f"{path.stem}_baked{path.suffix or '.blend'}") for path in inputs]
    elif len(inputs) == 1 and not Path(output).is_dir():
        outputs = [Path(output)]
    else:
        folder = Path(output)
        if folder.exists() and not folder.is_dir():
            raise CliError(USAGE, f"--output {output}: with several files it must be a folder")
        outputs = [folder / path.name for path in inputs]
    if len({p.resolve() for p in outputs}) != len(outputs):
        raise CliError(USAGE, "two inputs would be written to the same output file")
    for target in outputs:
        check_writable(target)
    if not overwrite:
        for source, target in zip(inputs, outputs, strict=True):
            if target.resolve() == source.resolve():
                raise CliError(FILE_ERROR, f"{target}: refusing to overwrite the input (pass --overwrite)")
            if target.exists():
                raise CliError(FILE_ERROR, f"{target}: already exists (pass --overwrite)")
    return list(zip(inputs, outputs, strict=True))


def check_writable(target):
    """Raise CliError(OUTPUT_ERROR) unless a file can be created at ``target`` (its folder, or the nearest folder
    above it that exists, is tried with a temporary file, removed at once: permissions, read-only disks and ACLs
    all count), so that a bake is never run for an output that cannot be saved."""
    folder = target.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if target.is_dir():
        raise CliError(OUTPUT_ERROR, f"--output {target}: is a folder, not a file")
    if not folder.is_dir():
        raise CliError(OUTPUT_ERROR, f"--output {target}: cannot be written, {folder} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise CliError(OUTPUT_ERROR, f"--output {target}: cannot be written in {folder} ({reason})") from error


def _negative_ranges(argv):
    """``argv`` with ``--frames -5--1`` (or ``-f -5--1``) joined into ``--frames=-5--1``: argparse takes a value
    starting with '-' for an option."""
    out = []
    args = iter(argv)
    for arg in args:
        if arg in ("--frames", "-f"):
            value = next(args, None)
            if value is not None and value.startswith("-") and _RANGE.match(value):
                out.append(f"--frames={value}")
                continue
            out.append(arg)
            if value is not None:
                out.append(value)
            continue
        out.append(arg)
    return out


def _rigs(bpy, name):
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise CliError(NO_RIG, f"no object named '{name}'")
        if obj.type != "ARMATURE":
            raise CliError(NO_RIG, f"'{name}' is a {obj.type.lower()}, not an armature")
        if not len(obj.procedural_legs.legs):
            raise CliError(NO_RIG, f"'{name}' has no legs (add legs in Blender first)")
        return [obj]
    rigs = [o for o in bpy.data.objects if o.type == "ARMATURE" and len(o.procedural_legs.legs)]
    if not rigs:
        raise CliError(NO_RIG, "no armature with legs in this file (add legs in Blender first)")
    return rigs


def bake_file(args, source, target, say):
    """Open ``source``, bake its rigs, save to ``target``; returns an exit code."""
    import bpy

    from .blender import bake

    try:
        bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    except RuntimeError as error:
        raise CliError(FILE_ERROR, f"cannot open: {str(error).strip()}") from error
    scene = bpy.data.scenes.get(args.scene) if args.scene else bpy.context.scene
    if scene is None:
        raise CliError(NO_RIG, f"no scene named '{args.scene}'")
    rigs = _rigs(bpy, args.object)
    mode = "REDUCE" if args.reduce is not None else "SPARSE" if args.sparse is not None else \
        "STEP" if args.step else "EVERY"
    start, end = args.frames or (scene.frame_start, scene.frame_end)
    code, ready = OK, []
    for obj in rigs:  # every rig checked first; the good ones are baked together in one pass
        if obj.name not in scene.objects:
            say(f"{source}: '{obj.name}' is not in scene '{scene.name}'", error=True)
            code = max(code, NO_RIG)
            continue
        try:
            bake.check_bakeable(obj, start, end)
        except bake.BakeError as error:
            say(f"{source}: '{obj.name}': {error}", error=True)
            code = max(code, BAKE_FAILED)
            continue
        ready.append(obj)
    baked = 0
    if ready:
        job = bake.BakeJob(scene, ready, start, end, mode=mode, step=args.step or 1,
                           tolerance=args.reduce or args.sparse or bake.DEFAULT_TOLERANCE, use_nla=args.nla)
        try:
            job.run()
        except Exception as error:  # an error in the walk: nothing of this file is baked
            detail = str(error) if isinstance(error, bake.BakeError) else f"{type(error).__name__}: {error}"
            say(f"{source}: bake failed, nothing changed: {detail}", error=True)
            return max(code, BAKE_FAILED)
        for obj_name, result in zip([o.name for o in ready], job.results, strict=True):
            baked += 1
            checked = f", feet within {result.max_foot_error * 1000:.2f} mm" if result.verified else ""
            if result.attempts and not result.verified:
                checked = f", WARNING: feet up to {result.max_foot_error * 1000:.2f} mm from the walk"
            say(f"{source}: baked '{obj_name}' frames {start}-{end} into action '{result.action_name}'"
                f"{' (NLA track)' if result.nla_track else ''}: {result.keys} keys{checked}{result.slow_path_note}")
    if baked:  # a file where every bake failed is not written
        target.parent.mkdir(parents=True, exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(target), check_existing=False, copy=False)
        say(f"{source}: saved {target}")
    return code


def run_bake(args):
    def say(message, error=False):
        if error:
            print(f"error: {message}", file=sys.stderr)
        elif not args.quiet:
            print(message)

    if args.step is not None and args.step < 1:
        say("--step must be at least 1", error=True)
        return USAGE
    for option, value in (("--reduce", args.reduce), ("--sparse", args.sparse)):
        if value is not None and not value > 0:
            say(f"{option} needs a tolerance above 0", error=True)
            return USAGE
    try:
        pairs = output_paths(args.files, args.output, args.overwrite)
    except CliError as error:
        say(str(error), error=True)
        return error.code
    try:
        import bpy  # noqa: F401
    except ImportError:
        say("the bpy module is missing: pip install bpy (or run inside Blender, see --help)", error=True)
        return BAKE_FAILED
    _ensure_registered()
    code = OK
    for source, target in pairs:
        try:
            code = max(code, bake_file(args, source, target, say))
        except CliError as error:
            say(f"{source}: {error}", error=True)
            code = max(code, error.code)
    return code


def main(argv=None):
    """Run the command line; returns the exit code (does not exit)."""
    parser = build_parser()
    try:
        args = parser.parse_args(_negative_ranges(sys.argv[1:] if argv is None else list(argv)))
    except SystemExit as exit_:  # --help (0) and argument errors (2)
        return int(exit_.code or 0)
    return args.run(args)


def _exit(code):
    """Leave with ``code``. bpy 4.x as a module fails while the interpreter shuts down once a property with an
    update callback was registered (4.2 crashes, 4.5 hangs; 5.0 and 5.3 do not), which would replace our exit
    code or never exit: skip the shutdown there."""
    sys.stdout.flush()
    sys.stderr.flush()
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (5, 0, 0):
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    _exit(main())
