"""Dir2Grasp (DHAGrasp Sec. IV-B2, B3): affordance directions -> dual-hand grasps, and test-time adaptation.

    from dhagrasp_warp.dir2grasp import Dir2Grasp, TTAConfig
    model = Dir2Grasp.load("dir2grasp.pt", "cpu")

``python -m dhagrasp_warp.dir2grasp train DATA --out CKPT`` trains on a SymOpt dataset folder;
``... predict DATA --dir2grasp CKPT --out DIR`` regenerates its grasps from their own directions.
See docs/dir2grasp.md.
"""

from ..dual_hands import DualHands
from .losses import LossConfig, dir2grasp_loss, l_pen
from .model import Dir2Grasp, Dir2GraspConfig, Dir2GraspOutput, object_diameter
from .train import TrainConfig, TrainingSet, build_training_set, train
from .tta import TTAConfig, TTAEnergy, TTAResult, adapt

__all__ = ["Dir2Grasp", "Dir2GraspConfig", "Dir2GraspOutput", "DualHands", "LossConfig", "TTAConfig", "TTAEnergy",
           "TTAResult", "TrainConfig", "TrainingSet", "adapt", "build_training_set", "dir2grasp_loss", "l_pen",
           "object_diameter", "train"]
