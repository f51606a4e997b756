"""`CameraReplay`: a recorded depth (and label) feed as a camera's image ports."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I

from dexdrake.hardware.camera_replay import Replay


class CameraReplay(LeafSystem):
    """Plays a `dexdrake.hardware.camera_replay.Replay` as a camera's outputs.

    .. pydrake_system::

        name: CameraReplay
        output_ports:
        - depth_image
        - label_image (when the replay has labels)
        - X_WB

    ``depth_image`` is an ImageDepth32F in metres, ``label_image`` an ImageLabel16I; frame
    ``floor(t * fps)`` of the recording at time t (s), the last frame after the end. ``X_WB`` is the
    pose of the camera's sensor body B that puts the depth camera at the recorded X_WC given its
    mounting ``X_BC`` (the scenario camera's ``X_BD``), so consumers that compose X_WB · X_BC (the
    station's ``<camera>.X_WC`` convention, an RgbdSensor's body pose) see the recorded pose. Outputs depend on time only.
    """

    def __init__(self, replay: Replay, X_BC: RigidTransform):
        super().__init__()
        self._depth = [self._make_depth(image) for image in replay.depth]
        self._label = None if replay.label is None else [self._make_label(image) for image in replay.label]
        self._fps = max(float(replay.fps), 1e-9)
        self._X_WB = RigidTransform(np.asarray(replay.X_WC)) @ X_BC.inverse()
        ticket = {self.time_ticket()}
        self.DeclareAbstractOutputPort("depth_image", lambda: AbstractValue.Make(ImageDepth32F()),
                                       lambda context, output: output.set_value(self._depth[self._frame(context)]),
                                       prerequisites_of_calc=ticket)
        if self._label is not None:
            self.DeclareAbstractOutputPort("label_image", lambda: AbstractValue.Make(ImageLabel16I()),
                                           lambda context, output: output.set_value(self._label[self._frame(context)]),
                                           prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()),
                                       lambda context, output: output.set_value(self._X_WB),
                                       prerequisites_of_calc={self.nothing_ticket()})

    def _frame(self, context) -> int:
        return int(min(max(np.floor(context.get_time() * self._fps), 0), len(self._depth) - 1))

    @staticmethod
    def _make_depth(array) -> ImageDepth32F:
        height, width = array.shape
        image = ImageDepth32F(width, height)
        image.mutable_data[:, :, 0] = array
        return image

    @staticmethod
    def _make_label(array) -> ImageLabel16I:
        height, width = array.shape
        image = ImageLabel16I(width, height)
        image.mutable_data[:, :, 0] = array
        return image
