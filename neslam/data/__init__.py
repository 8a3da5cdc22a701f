"""RGB-D datasets: one frame type, one dataset interface, loaders for TUM, Replica, ScanNet."""

from neslam.data.detect import detect_layout, open_dataset
from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.data.replica import ReplicaDataset
from neslam.data.scannet import ScanNetDataset
from neslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from neslam.data.tum import TUMDataset

__all__ = [
    "RGBDDataset", "RGBDFrame", "ReplicaDataset", "ScanNetDataset", "TUMDataset",
    "detect_layout", "open_dataset", "read_tum_trajectory", "write_tum_trajectory",
]
