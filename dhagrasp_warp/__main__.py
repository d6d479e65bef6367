"""``dhagrasp SUBCOMMAND ...`` (or ``python -m dhagrasp_warp SUBCOMMAND ...``): one entry point that
hands the rest of the command line to the module's own ``main(argv)``; ``python -m
dhagrasp_warp.<module>`` keeps working."""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module whose main(argv) runs it, one line of help)
COMMANDS = {
    "symopt": ("dhagrasp_warp.symopt.__main__", "SymOpt: right-hand grasps -> a dual-hand dataset folder (paper Sec. III)"),
    "seed": ("dhagrasp_warp.seed", "single right-hand seed grasps for any mesh (DexGraspNet's formulation)"),
    "validate": ("dhagrasp_warp.validate", "hold-the-object validation in Newton: six directions x frictions (Table II)"),
    "evaluate": ("dhagrasp_warp.evaluate", "the paper's metrics of a dual-hand dataset (Tables III and IV)"),
    "scenes": ("dhagrasp_warp.scenes.__main__", "USD scenes of a dataset's grasps (export, check)"),
    "view": ("dhagrasp_warp.view.__main__", "browse a dataset in a web browser (Viser)"),
    "render": ("dhagrasp_warp.render", "render one grasp to a PNG (matplotlib)"),
    "labels": ("dhagrasp_warp.labels", "DualHands-Sem affordance labels of a dual-hand dataset (Sec. III-C)"),
    "text2dir": ("dhagrasp_warp.text2dir.__main__", "train/run Text2Dir: text -> affordance directions (Sec. IV)"),
    "dir2grasp": ("dhagrasp_warp.dir2grasp.__main__", "train/run Dir2Grasp: directions -> dual-hand grasps (Sec. IV)"),
    "generate": ("dhagrasp_warp.generate", "text -> dual-hand grasps with trained Text2Dir + Dir2Grasp"),
    "dataset": ("dhagrasp_warp.dataset", "export/import: DexGraspNet, BimanGrasp, DexGraspBench, Parquet"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: dhagrasp SUBCOMMAND [ARGS ...]   (dhagrasp SUBCOMMAND --help for its options)", "",
             "dual-hand dexterous grasps (SymOpt, DHAGrasp) on Warp and Newton", "", "subcommands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if argv[0] in ("-V", "--version"):
        from . import __version__

        print(f"dhagrasp-warp {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown subcommand {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    code = importlib.import_module(COMMANDS[name][0]).main(rest)
    return 0 if code is None else int(code)


if __name__ == "__main__":
    sys.exit(main())
