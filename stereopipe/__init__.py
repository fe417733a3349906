"""stereopipe: calibration + stereo pair -> rectified images, disparity, metric depth, point cloud, mesh.

The flow is a :class:`Pipeline` of stages over a :class:`StereoFrame`::

    from calib.io import load_calibration
    from stereopipe import Pipeline, StereoFrame, read_image

    calib = load_calibration("calib.txt")
    frame = StereoFrame(read_image("im0.png"), read_image("im1.png"), calib)
    frame = Pipeline.default(method="sgm")(frame)
    frame.depth, frame.cloud   # H x W metres (NaN invalid), a stereopipe.cloud.PointCloud (numpy)

Each stage (``stereopipe.rectify.RectifyStage``, ``stereopipe.matchers.DisparityStage``,
``stereopipe.depth.DepthStage``, ``stereopipe.pointcloud.PointCloudStage``, ``stereopipe.mesh.MeshStage``)
can also be used alone.
"""

from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.pipeline import Pipeline
from stereopipe.stage import Stage

__all__ = ["Pipeline", "Stage", "StereoFrame", "read_image"]
