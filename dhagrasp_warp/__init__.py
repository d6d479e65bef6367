"""dhagrasp-warp: dual-hand dexterous grasps on Warp kernels and Newton.

Importing the package is light: torch, warp, trimesh and numpy are loaded by
the modules that use them; pxr, matplotlib, newton and mujoco only where needed.

A small API for notebooks, loaded on first use (the names avoid the subpackages ``symopt``,
``validate`` and ``view``)::

    import dhagrasp_warp as dw
    report = dw.run_symopt("out/demo", max_sources=30)   # SymOpt on the demo set (or source="folder")
    ds = dw.load("out/demo")                              # a Dataset: ds.codes, ds.grasps(code)
    result = dw.run_validation("out/demo", limit=10, backend="mujoco-c")  # result.success("ours")
    dw.export_dataset("out/demo", "out/demo-parquet", "parquet")
"""

__version__ = "0.1.0"

__all__ = ["load", "run_symopt", "run_validation", "export_dataset", "open_viewer", "Dataset", "DatasetError",
           "ShadowHand", "SymOptConfig"]


def load(folder):
    """The dataset folder ``folder`` opened for reading (:class:`dhagrasp_warp.dataset.Dataset`)."""
    from .dataset import Dataset

    return Dataset(folder)


def run_symopt(out, source=None, codes=None, device: str = "cpu", progress: bool = True, **config):
    """SymOpt (paper Sec. III) on the right-hand grasps of the dataset folder ``source`` (default:
    the built-in demo set and its seeds), written to the dataset folder ``out``; ``config`` are
    :class:`dhagrasp_warp.symopt.SymOptConfig` fields (``steps``, ``max_sources``, ...). Returns the
    :class:`~dhagrasp_warp.symopt.RunReport`."""
    from .symopt import SymOptConfig, dataset_sources, demo_sources
    from .symopt import run_symopt as run

    sources = demo_sources(codes) if source is None else dataset_sources(source, codes)
    inputs = {"source": "built-in demo set" if source is None else str(source)}
    return run(sources, out, SymOptConfig(**config), device=device, inputs=inputs, progress=progress)


def run_validation(folder, frictions=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0), limit=None, device=None, out=None,
                   backend: str = "newton", **settings):
    """Validate the grasps of ``folder`` in Newton (or ``backend="mujoco-c"``: MuJoCo C on the CPU)
    over six gravity directions x ``frictions``, at most ``limit`` grasps per object; ``settings``
    are ``SimSettings`` fields. With ``out``, also write
    trials.npz, summary.md, success.png and validation.json there. Returns the ValidationResult."""
    from .sim.scene import SimSettings
    from .sim.validate import validate_dataset

    result = validate_dataset(folder, frictions, SimSettings(**settings), device=device, limit=limit,
                              backend=backend)
    if out is not None:
        from .sim.report import write_report

        write_report(result, out)
    return result


def export_dataset(folder, out, format: str):
    """Export a dataset folder: ``format`` is dexgraspnet, bimangrasp, dexgraspbench or parquet."""
    if format == "dexgraspbench":
        from .store.dexgraspbench import export_dexgraspbench

        return export_dexgraspbench(folder, out)
    if format == "parquet":
        from .store.parquet import export_parquet

        return export_parquet(folder, out)
    from .interop import export_dataset as export

    return export(folder, out, format)


def open_viewer(folder, validation=None, host: str = "127.0.0.1", port: int = 8080):
    """Start the browser viewer of ``folder`` (returns the ``viser.ViserServer``; ``.stop()`` ends it)."""
    from .view.app import serve

    return serve(folder, validation, host, port)[0]


#: classes reachable from the top level, imported on first access (PEP 562 module __getattr__)
_LAZY = {"Dataset": "dataset", "DatasetError": "dataset", "ShadowHand": "hand", "SymOptConfig": "symopt"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
