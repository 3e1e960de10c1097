"""Real tactile sensors behind the simulator's :class:`~tacdex.sim.frame.TactileSensor`
interface: :class:`CameraGelSlim` (a camera, a video or an image folder)."""

from tacdex.sensor.camera import CameraConfig, CameraGelSlim, EndOfStream

__all__ = ["CameraConfig", "CameraGelSlim", "EndOfStream"]
