"""Dataset readers: each returns :class:`StereoSample` and has ``__len__``, ``__getitem__``, ``.ids``."""

from svs_model.data.kitti_raw import KittiRawDataset
from svs_model.data.kitti_stereo import KittiStereoDataset
from svs_model.data.middlebury import MiddleburyDataset
from svs_model.data.sample import StereoSample
from svs_model.data.sceneflow import SceneFlowDataset

__all__ = ["KittiRawDataset", "KittiStereoDataset", "MiddleburyDataset", "SceneFlowDataset",
           "StereoSample"]
