"""neslam: neural implicit RGB-D SLAM (NeSLAM) on one kornia/OpenCV geometry layer."""

__version__ = "0.1.0"
