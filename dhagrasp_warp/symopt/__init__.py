"""SymOpt (paper Sec. III): ``python -m dhagrasp_warp.symopt`` turns right-hand grasps into dual-hand grasps."""

from .core import PairEnergy, SymOptConfig, optimise_pairs, symopt_object
from .run import RunReport, Source, dataset_sources, demo_sources, dexgraspnet_sources, run_symopt
from .stream import optimise_stream, symopt_objects

__all__ = ["PairEnergy", "SymOptConfig", "optimise_pairs", "symopt_object", "RunReport", "Source",
           "dataset_sources", "demo_sources", "dexgraspnet_sources", "run_symopt", "optimise_stream", "symopt_objects"]
