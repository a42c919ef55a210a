"""Basler machine-vision cameras through pypylon, Basler's own binding (its wheel ships the pylon
runtime and its camera emulation: `PYLON_CAMEMU=N` before pylon starts gives N emulated cameras,
serials 0815-0000, 0815-0001, ...).

A `PylonCamera` is one camera opened by its serial number and configured from its camera table
(AOI, pixel format, exposure, gain, frame rate, trigger, buffers). Frames are triggered together:
a software trigger the capture sends to every camera (`trigger`), or a hardware trigger on a
named input line shared with the other cameras. `poll` hands over every frame waiting, without
blocking, with the camera's frame counter (BlockID), its own timestamp (ticks; 0 where it has
none, as the emulator) and the host time of receipt the caller gives; a failed buffer is a
`Grabbed` without an image and its error. A camera that is unplugged is seen by `removed()`;
`close()` then lets the capture reopen it when it is back, without a restart of the process.

GenICam feature names changed between camera generations (`ExposureTimeAbs` on older cameras and
the emulator, `ExposureTime` on newer ones; `GainRaw`/`Gain`; `AcquisitionFrameRateAbs`/
`AcquisitionFrameRate`): each setting is written to the first name the camera has.

pypylon is an optional dependency (`pip install ttbot[pylon]`): it is imported when a pylon
camera is first opened, and its absence is one DeviceError.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ttbot.errors import DeviceError
from ttbot.perception.camera import CameraConfig, PylonConfig

EMULATOR_CLASS = "BaslerCamEmu"
TICKS_PER_S = 1e9  # pylon cameras' timestamp ticks (GigE and USB3 cameras count ns; GevTimestampTickFrequency)
TO_BGR = {  # the detector looks for the ball's colour in BGR
    "Mono8": cv2.COLOR_GRAY2BGR,
    "BayerRG8": cv2.COLOR_BayerRG2BGR,
    "BayerBG8": cv2.COLOR_BayerBG2BGR,
    "BayerGR8": cv2.COLOR_BayerGR2BGR,
    "BayerGB8": cv2.COLOR_BayerGB2BGR,
    "RGB8": cv2.COLOR_RGB2BGR,
    "RGB8Packed": cv2.COLOR_RGB2BGR,
}
NO_CONVERSION = ("BGR8", "BGR8Packed")


def sdk() -> tuple[Any, Any]:
    """pypylon's `pylon` and `genicam` modules, or one DeviceError saying how to install them."""
    try:
        from pypylon import genicam, pylon
    except ImportError:
        raise DeviceError("pylon cameras need pypylon: pip install 'ttbot[pylon]'") from None
    return pylon, genicam


@dataclass(frozen=True)
class Grabbed:
    """One frame as a camera delivered it: its counter, its own clock, when the host had it."""

    camera: str
    frame_id: int  # the camera's BlockID: +1 per frame it exposed, failed ones included
    t_camera_ticks: int  # the camera's timestamp (0: it has none)
    t_received_s: float  # host time of receipt [s] (the caller's clock)
    image: np.ndarray | None  # BGR, or None for a failed buffer
    error: str = ""  # why the buffer failed ("" for a good frame)


@dataclass(frozen=True)
class DeviceSummary:
    """What `ttbot cameras list` shows of one camera the SDK finds."""

    vendor: str
    model: str
    serial: str
    interface: str
    pixel_format: str
    aoi: str  # WIDTHxHEIGHT+X+Y
    max_rate_hz: float | None
    note: str = ""  # e.g. "held by another process"


def feature(nodemap: Any, names: Sequence[str]) -> Any | None:
    """The first of these GenICam features the camera has (old and new names), or None."""
    _, genicam = sdk()
    for name in names:
        node = nodemap.GetNode(name)
        if node is not None and genicam.IsAvailable(node):
            return node
    return None


def write(nodemap: Any, names: Sequence[str], value: Any, camera: str) -> None:
    """Write `value` to the first feature of `names` the camera has; one DeviceError if none can take it."""
    _, genicam = sdk()
    node = feature(nodemap, names)
    if node is None or not genicam.IsWritable(node):
        raise DeviceError(f"camera {camera}: no writable feature {' or '.join(names)}")
    try:
        node.SetValue(value)
    except genicam.GenericException as err:
        raise DeviceError(f"camera {camera}: {names[0]} = {value!r} refused: {_first_line(err)}") from None


def read(nodemap: Any, names: Sequence[str]) -> Any | None:
    node = feature(nodemap, names)
    if node is None:
        return None
    try:
        return node.GetValue()
    except Exception:  # any: a feature unreadable in this state is shown as absent
        return None


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


def devices(emulated: int = 0) -> list[Any]:
    """Every camera the SDK finds (device infos); `emulated` > 0 asks for that many emulated ones."""
    if emulated:
        os.environ.setdefault("PYLON_CAMEMU", str(emulated))  # read when pylon's transport layers load
    pylon, _ = sdk()
    return list(pylon.TlFactory.GetInstance().EnumerateDevices())


def summarise(info: Any) -> DeviceSummary:
    """Open the camera just long enough to read its format, AOI and highest rate."""
    pylon, genicam = sdk()
    base = {
        "vendor": info.GetVendorName(),
        "model": info.GetModelName(),
        "serial": info.GetSerialNumber(),
        "interface": info.GetDeviceClass(),
    }
    camera = pylon.InstantCamera(pylon.TlFactory.GetInstance().CreateDevice(info))
    try:
        camera.Open()
    except genicam.GenericException as err:
        return DeviceSummary(**base, pixel_format="?", aoi="?", max_rate_hz=None, note=_held(err))
    try:
        nodemap = camera.GetNodeMap()
        aoi = "{}x{}+{}+{}".format(*(read(nodemap, [n]) for n in ("Width", "Height", "OffsetX", "OffsetY")))
        rate = feature(nodemap, ["AcquisitionFrameRate", "AcquisitionFrameRateAbs"])
        max_rate = float(rate.GetMax()) if rate is not None else None
        result = read(nodemap, ["ResultingFrameRate", "ResultingFrameRateAbs"])
        if result is not None:
            max_rate = float(result) if max_rate is None else min(max_rate, float(result))
        return DeviceSummary(**base, pixel_format=str(read(nodemap, ["PixelFormat"])), aoi=aoi, max_rate_hz=max_rate)
    finally:
        camera.Close()


def _held(err: Exception) -> str:
    text = _first_line(err)
    return "held by another process" if "controlled by another application" in str(err) else text


class PylonCamera:
    """One configured camera: open, grab, trigger, poll, close (see the module docstring)."""

    def __init__(self, name: str, cfg: CameraConfig) -> None:
        self.name = name
        self.cfg = cfg
        self.device: PylonConfig = cfg.device
        self.camera: Any = None
        self.convert = None if self.device.pixel_format in NO_CONVERSION else TO_BGR.get(self.device.pixel_format)
        if self.convert is None and self.device.pixel_format not in NO_CONVERSION:
            raise DeviceError(
                f"camera {name}: pixel format {self.device.pixel_format!r} is not one of "
                f"{', '.join([*TO_BGR, *NO_CONVERSION])}"
            )

    @property
    def is_open(self) -> bool:
        return self.camera is not None and self.camera.IsOpen()

    def open(self) -> None:
        """Find the camera by serial, open, configure and start grabbing; DeviceError naming it if it
        is missing, held by another process, or refuses a setting."""
        pylon, genicam = sdk()
        factory = pylon.TlFactory.GetInstance()
        found = [d for d in factory.EnumerateDevices() if d.GetSerialNumber() == self.device.serial]
        if not found:
            raise DeviceError(f"camera {self.name}: no pylon camera with serial {self.device.serial!r}")
        camera = pylon.InstantCamera(factory.CreateDevice(found[0]))
        try:
            camera.Open()
        except genicam.GenericException as err:
            camera.DestroyDevice()
            raise DeviceError(f"camera {self.name}: pylon camera {self.device.serial} {_held(err)}") from None
        try:
            self._configure(camera)
            camera.MaxNumBuffer.Value = self.device.buffers
            camera.StartGrabbing(pylon.GrabStrategy_OneByOne)
        except genicam.GenericException as err:
            camera.Close()
            camera.DestroyDevice()
            raise DeviceError(f"camera {self.name}: cannot start grabbing: {_first_line(err)}") from None
        except DeviceError:
            camera.Close()
            camera.DestroyDevice()
            raise
        self.camera = camera

    def _configure(self, camera: Any) -> None:
        nodemap = camera.GetNodeMap()
        d, c = self.device, self.cfg
        write(nodemap, ["PixelFormat"], d.pixel_format, self.name)
        for names, value in (
            (["OffsetX"], 0),
            (["OffsetY"], 0),
            (["Width"], c.width),
            (["Height"], c.height),
            (["OffsetX"], d.offset_x),
            (["OffsetY"], d.offset_y),
        ):
            write(nodemap, names, value, self.name)
        write(nodemap, ["ExposureTime", "ExposureTimeAbs"], c.exposure_s * 1e6, self.name)
        if feature(nodemap, ["Gain", "GainAbs"]) is not None:
            write(nodemap, ["Gain", "GainAbs"], d.gain_db, self.name)
        if feature(nodemap, ["AcquisitionFrameRateEnable"]) is not None:
            write(nodemap, ["AcquisitionFrameRateEnable"], d.trigger == "free", self.name)
        if d.trigger == "free":
            write(nodemap, ["AcquisitionFrameRate", "AcquisitionFrameRateAbs"], c.fps, self.name)
        write(nodemap, ["TriggerSelector"], "FrameStart", self.name)
        write(nodemap, ["TriggerMode"], "Off" if d.trigger == "free" else "On", self.name)
        if d.trigger != "free":
            write(nodemap, ["TriggerSource"], "Software" if d.trigger == "software" else d.trigger_line, self.name)
            if d.trigger == "hardware":
                write(nodemap, ["TriggerActivation"], d.trigger_activation, self.name)
        if d.image_folder:
            write(nodemap, ["TestImageSelector", "TestPattern"], "Off", self.name)
            write(nodemap, ["ImageFileMode"], "On", self.name)
            write(nodemap, ["ImageFilename"], d.image_folder, self.name)

    def trigger(self) -> bool:
        """Send the software trigger; False when the camera is not ready for one (a missed trigger)."""
        pylon, genicam = sdk()
        try:
            if not self.camera.WaitForFrameTriggerReady(0, pylon.TimeoutHandling_Return):
                return False
            self.camera.ExecuteSoftwareTrigger()
        except genicam.GenericException:
            return False
        return True

    def poll(self, now_s: float) -> list[Grabbed]:
        """Every result waiting, without blocking (each buffer released to the camera at once)."""
        pylon, genicam = sdk()
        out: list[Grabbed] = []
        while True:
            try:
                result = self.camera.RetrieveResult(0, pylon.TimeoutHandling_Return)
            except genicam.GenericException:
                return out  # the device is gone: removed() tells
            if result is None or not result.IsValid():
                return out
            try:
                if result.GrabSucceeded():
                    out.append(
                        Grabbed(self.name, int(result.BlockID), int(result.TimeStamp), now_s, self._bgr(result.Array))
                    )
                else:
                    error = f"{result.GetErrorDescription()} (0x{result.GetErrorCode():x})"
                    out.append(Grabbed(self.name, int(result.BlockID), int(result.TimeStamp), now_s, None, error))
            finally:
                result.Release()

    def _bgr(self, image: np.ndarray) -> np.ndarray:
        if self.convert is None:
            return np.ascontiguousarray(image)
        return cv2.cvtColor(image, self.convert)

    def removed(self) -> bool:
        """The camera was unplugged (or its link lost): close and reopen it when it is back."""
        return self.camera is not None and bool(self.camera.IsCameraDeviceRemoved())

    def close(self) -> None:
        """Stop grabbing and release the device (safe to call on a removed or closed camera)."""
        if self.camera is None:
            return
        _, genicam = sdk()
        camera, self.camera = self.camera, None
        for step in (camera.StopGrabbing, camera.Close, camera.DestroyDevice):
            try:
                step()
            except genicam.GenericException:
                continue  # a removed device refuses the orderly steps; what is left is released
