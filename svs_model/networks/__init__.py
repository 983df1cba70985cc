"""The networks: VGG16 backbone, view synthesis (VSN), stereo matching (DispNetC /
DispFullNet) and the end-to-end SVSNet."""

from svs_model.networks.dispnet import DispFullNet, DispNetC
from svs_model.networks.svsnet import STAGE_PARTS, SVSNet
from svs_model.networks.vgg import VGG16Features, load_vgg16_weights
from svs_model.networks.vsn import ViewSynthesisNet

__all__ = ["DispFullNet", "DispNetC", "STAGE_PARTS", "SVSNet", "VGG16Features",
           "ViewSynthesisNet", "load_vgg16_weights"]
