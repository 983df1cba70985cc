"""Evaluation: the paper's protocols written out once.

``metrics`` (pure per-pixel functions) <- ``depth_protocol`` / ``stereo_protocol`` (the
Eigen / KITTI protocols) <- ``baselines`` (OpenCV BM / SGBM) <- ``runner`` (method x
dataset -> scores) <- ``report`` (markdown, JSON) <- ``reproduce`` (the paper's tables).
"""
