"""SVS-Synth: ray-cast driving and flying worlds with exact ground truth.

Import order is one-way: ``raycast`` (rays, primitives) <- ``world`` (scene layouts) <-
``textures`` <- ``render`` (shading) <- ``lidar`` <- ``scene`` (one stereo scene with its
GT) <- ``write`` (real dataset layouts on disk); ``rig`` (the camera a scene is seen
through: KITTI's or drawn per scene) depends on none of them.
"""
