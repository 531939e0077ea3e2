"""`dexfruit hardware check`: which of the rig's devices this machine can reach, and what
is missing, before anything moves.

It opens each /dev/video* node with OpenCV's V4L2 backend and reads a frame, lists
RealSense serial numbers (pyrealsense2), says whether pyspacemouse imports, and, given an
address, connects to the xArm (nothing is sent that moves or enables it) for its firmware
version. `ready` is true when a camera answers and, if an address was given, the xArm did.
"""

from __future__ import annotations

import glob
import importlib
import ipaddress
import threading
from collections.abc import Callable
from typing import Any

from dexfruit.robot.xarm import describe_controller_code, import_sdk

HARDWARE_EXTRA = "pip install 'dexfruit[hardware]'"
"""How to install the optional hardware libraries."""


def probe_opencv_cameras(pattern: str = "/dev/video*") -> list[dict[str, Any]]:
    """Every video node matching ``pattern``: whether it opens and gives a frame, and the
    frame's size (metadata nodes of one camera do not open)."""
    import cv2

    found = []
    for path in sorted(glob.glob(pattern), key=lambda p: (len(p), p)):
        capture = cv2.VideoCapture(path, cv2.CAP_V4L2)
        try:
            ok, frame = capture.read() if capture.isOpened() else (False, None)
        finally:
            capture.release()
        entry: dict[str, Any] = {"path": path, "index": _index(path), "opens": bool(ok)}
        if ok:
            entry["size"] = [int(frame.shape[1]), int(frame.shape[0])]
        found.append(entry)
    return found


def _index(path: str) -> int | None:
    digits = path.removeprefix("/dev/video")
    return int(digits) if digits.isdigit() else None


def probe_realsense() -> dict[str, Any]:
    """RealSense cameras by serial number, or why they cannot be listed."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        return {
            "available": False,
            "serials": [],
            "note": f"pyrealsense2 not installed: {HARDWARE_EXTRA}",
        }
    devices = rs.context().query_devices()
    serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
    return {"available": True, "serials": serials}


def probe_spacemouse() -> dict[str, Any]:
    """Whether pyspacemouse imports (it also needs the system hidapi library)."""
    try:
        importlib.import_module("pyspacemouse")
    except Exception as err:  # ImportError, or OSError when hidapi itself is missing
        return {"importable": False, "note": f"pyspacemouse unusable ({err}): {HARDWARE_EXTRA}"}
    return {"importable": True}


def probe_xarm(ip: str, api: Callable[..., Any] | None = None, timeout: float = 5.0) -> dict:
    """Connect to the xArm at ``ip`` (at most ``timeout`` s), read its firmware version and
    error codes, and disconnect; ``api`` is the SDK's `XArmAPI` or a stand-in."""
    xarm = import_sdk()
    report: dict[str, Any] = {"ip": ip, "sdk_version": xarm.version.__version__}
    try:
        ipaddress.ip_address(ip)
    except ValueError:
        return report | {"reachable": False, "note": f"{ip!r} is not an IP address"}
    api = api or xarm.wrapper.XArmAPI
    answer: dict[str, Any] = {}

    def reach() -> None:  # in a thread: the SDK's connect has no overall timeout
        try:
            arm = api(ip, is_radian=True)
            answer["firmware_version"] = arm.version if arm.connected else None
            code, (error, warning) = arm.get_err_warn_code() if arm.connected else (-1, (0, 0))
            if code == 0:
                answer["error_code"], answer["warn_code"] = error, warning
            arm.disconnect()
        except Exception as err:  # the SDK raises a bare Exception when its socket fails
            answer["error"] = str(err)

    thread = threading.Thread(target=reach, name="xarm check", daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        return report | {"reachable": False, "note": f"no answer from {ip} within {timeout:g} s"}
    if answer.get("firmware_version") is None:
        why = answer.get("error", "the connection did not open")
        return report | {"reachable": False, "note": f"cannot reach the xArm at {ip}: {why}"}
    report |= {"reachable": True} | answer
    if answer.get("error_code"):
        report["note"] = describe_controller_code(answer["error_code"])
    return report


def hardware_check(
    xarm_ip: str | None = None,
    api: Callable[..., Any] | None = None,
    video_pattern: str = "/dev/video*",
    timeout: float = 5.0,
) -> dict[str, Any]:
    """Everything `dexfruit hardware check` reports; see the module doc."""
    cameras = probe_opencv_cameras(video_pattern)
    report: dict[str, Any] = {
        "opencv_cameras": cameras,
        "realsense": probe_realsense(),
        "spacemouse": probe_spacemouse(),
        "xarm": None if xarm_ip is None else probe_xarm(xarm_ip, api, timeout),
    }
    missing = []
    if not any(c["opens"] for c in cameras) and not report["realsense"]["serials"]:
        missing.append(f"no camera answers (no {video_pattern} opens, no RealSense)")
    if not report["realsense"]["available"]:
        missing.append(report["realsense"]["note"])
    if not report["spacemouse"]["importable"]:
        missing.append(report["spacemouse"]["note"])
    if xarm_ip is None:
        missing.append("the xArm was not checked: give --xarm-ip")
    elif not report["xarm"]["reachable"]:
        missing.append(report["xarm"]["note"])
    report["missing"] = missing
    report["ready"] = bool(
        (any(c["opens"] for c in cameras) or report["realsense"]["serials"])
        and (xarm_ip is None or report["xarm"]["reachable"])
    )
    return report


def format_check(report: dict[str, Any]) -> str:
    """The report as lines for a person."""
    lines = []
    opened = [c for c in report["opencv_cameras"] if c["opens"]]
    for c in opened:
        lines.append(f"camera {c['path']} (index {c['index']}): {c['size'][0]}x{c['size'][1]}")
    if not opened:
        lines.append("OpenCV cameras: none opens")
    rs = report["realsense"]
    lines.append(
        "RealSense: " + (", ".join(rs["serials"]) or "none connected")
        if rs["available"]
        else f"RealSense: {rs['note']}"
    )
    lines.append(
        "SpaceMouse: pyspacemouse imports"
        if report["spacemouse"]["importable"]
        else f"SpaceMouse: {report['spacemouse']['note']}"
    )
    arm = report["xarm"]
    if arm is not None and arm["reachable"]:
        lines.append(
            f"xArm at {arm['ip']}: firmware {arm['firmware_version']}, SDK {arm['sdk_version']}"
            + (f"; {arm['note']}" if arm.get("note") else "")
        )
    elif arm is not None:
        lines.append(f"xArm at {arm['ip']}: {arm['note']} (SDK {arm['sdk_version']})")
    lines.append("missing: " + ("; ".join(report["missing"]) or "nothing"))
    lines.append("ready" if report["ready"] else "not ready")
    return "\n".join(lines)
