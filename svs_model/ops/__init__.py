"""The two custom ops of SVS: Deep3D's selection layer and DispNetC's 1D correlation.

Both are hand-written ``torch.autograd.Function`` s that save only their inputs for the
backward pass; ``reference`` holds plain loop / unfold versions to check them against.
"""

from svs_model.ops.correlation import correlation1d
from svs_model.ops.selection import primitive_disparity, selection

__all__ = ["correlation1d", "primitive_disparity", "selection"]
