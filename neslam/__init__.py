"""neslam: neural implicit RGB-D SLAM (NeSLAM) on one kornia/OpenCV geometry layer."""

__version__ = "0.1.0"


def __getattr__(name: str):
    # neslam.SLAM without importing torch at `import neslam`
    if name == "SLAM":
        from neslam.slam.stream import SLAM

        return SLAM
    raise AttributeError(f"module 'neslam' has no attribute {name!r}")
