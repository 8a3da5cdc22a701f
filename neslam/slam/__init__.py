"""Neural implicit RGB-D SLAM: tracking, mapping, the run (NeSLAM Sec. III-C, III-E)."""

from neslam.slam.config import SLAMConfig, load_config
from neslam.slam.stream import SLAM
from neslam.slam.system import NeSLAM

__all__ = ["NeSLAM", "SLAM", "SLAMConfig", "load_config"]
