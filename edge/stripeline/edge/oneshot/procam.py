"""Projector-camera calibration (one camera, one projector as an inverse camera): the format and its loaders.

Conventions (those of OpenCV's `stereoCalibrate` and of Bouguet's stereo toolbox with the camera as the
left device and the projector as the right one): intrinsics K (pixels) with OpenCV pixel coordinates (the
centre of the top-left pixel is (0, 0)), distortion (k1, k2, p1, p2[, k3[, k4, k5, k6]]) in OpenCV's
order, which is Bouguet's `kc`; a point X in camera coordinates is `R @ X + T` in projector coordinates
(T in mm, the unit of the board it was calibrated with).  The camera frame is the world frame.

Readers: OpenCV FileStorage YAML/XML/JSON (`cv2.FileStorage`), plain JSON (nested lists), Bouguet
`Calib_Results_stereo.m`-style text.  Every field is checked; a bad one is named in the error.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import StripelineError

PROCAM_FORMAT = "stripeline-procam/1"
UNITS = "K px (OpenCV pixel centres: top-left pixel at 0,0); T mm; X_projector = R X_camera + T"

# Accepted names of each field, canonical first: ours, Moreno & Taubin's procam tools, OpenCV's stereo sample.
ALIASES = {
    "cam_K": ("cam_K", "camera_matrix", "K1", "M1", "cam_matrix"),
    "cam_dist": ("cam_dist", "cam_kc", "distortion_coefficients", "D1", "dist1"),
    "cam_size": ("cam_size", "image_size", "cam_image_size"),
    "proj_K": ("proj_K", "projector_matrix", "K2", "M2", "proj_matrix"),
    "proj_dist": ("proj_dist", "proj_kc", "projector_distortion", "D2", "dist2"),
    "proj_size": ("proj_size", "projector_size", "proj_resolution"),
    "R": ("R",),
    "om": ("om", "rvec"),
    "T": ("T",),
}
WIDTH_HEIGHT = {"cam_size": (("cam_width", "image_width"), ("cam_height", "image_height")),
                "proj_size": (("proj_width", "projector_width"), ("proj_height", "projector_height"))}


class ProcamError(StripelineError):
    """A projector-camera calibration file is unusable; the message names the file and the field."""


@dataclass
class Device:
    """One pinhole device with lens distortion: a camera, or the projector as an inverse camera."""

    K: np.ndarray  # 3x3, px
    dist: np.ndarray  # (4|5|8|12|14,) OpenCV order
    size: tuple[int, int]  # (width, height) px


@dataclass
class ProcamCalibration:
    """Camera and projector intrinsics and the projector's pose in the camera frame."""

    camera: Device
    projector: Device
    R: np.ndarray  # 3x3: X_projector = R X_camera + T
    T: np.ndarray  # (3,) mm
    report: dict = field(default_factory=dict)
    source: str = ""

    @property
    def projector_centre(self) -> np.ndarray:
        """The projector's optical centre in camera coordinates, mm."""
        return -self.R.T @ self.T

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))

    def to_dict(self) -> dict:
        def dev(d):
            return {"K": d.K.tolist(), "dist": d.dist.tolist(), "size": list(d.size)}
        return {"format": PROCAM_FORMAT, "units": UNITS, "camera": dev(self.camera), "projector": dev(self.projector),
                "R": self.R.tolist(), "T": self.T.tolist(), "report": self.report}

    def save(self, path) -> None:
        """Plain JSON (.json) or OpenCV FileStorage YAML (.yml/.yaml/.xml) with the canonical field names."""
        p = Path(path)
        if p.suffix.lower() == ".json":
            p.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
            return
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise ProcamError(f"{p}: cannot write here")
        fs.write("format", PROCAM_FORMAT)
        fs.write("units", UNITS)
        for pre, d in (("cam", self.camera), ("proj", self.projector)):
            fs.write(f"{pre}_K", d.K)
            fs.write(f"{pre}_dist", d.dist.reshape(1, -1))
            fs.write(f"{pre}_width", int(d.size[0]))
            fs.write(f"{pre}_height", int(d.size[1]))
        fs.write("R", self.R)
        fs.write("T", self.T.reshape(3, 1))
        fs.release()

    @classmethod
    def load(cls, path) -> "ProcamCalibration":
        p = Path(path)
        if not p.is_file():
            raise ProcamError(f"{p}: procam calibration file not found")
        suffix = p.suffix.lower()
        if suffix == ".m":
            return from_fields(read_bouguet(p), str(p), bouguet=True)
        if suffix == ".json":
            return from_fields(read_json(p), str(p))
        if suffix in (".yml", ".yaml", ".xml"):
            return from_fields(read_filestorage(p), str(p))
        raise ProcamError(f"{p}: unknown kind of file; give OpenCV YAML/XML (.yml, .yaml, .xml), JSON (.json) "
                          f"or a Bouguet toolbox result (.m)")


# ---- readers: each returns {name: value} with numbers as numpy arrays or Python scalars -----------------

def read_json(path) -> dict:
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ProcamError(f"{p}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ProcamError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise ProcamError(f"{p}: expected a JSON object of fields (cam_K, cam_dist, proj_K, ..., R, T)")
    if isinstance(d.get("camera"), dict) or isinstance(d.get("projector"), dict):  # our own nested layout
        flat = {k: v for k, v in d.items() if k not in ("camera", "projector")}
        for pre, key in (("cam", "camera"), ("proj", "projector")):
            sub = d.get(key)
            if not isinstance(sub, dict):
                raise ProcamError(f"{p}: field '{key}' must be an object with K, dist and size")
            for name in ("K", "dist", "size"):
                if name in sub:
                    flat[f"{pre}_{name}"] = sub[name]
        d = flat
    # cv2.FileStorage's JSON writes matrices as {"type_id": "opencv-matrix", "rows", "cols", "dt", "data"}.
    return {k: _opencv_matrix(v, f"{p}: field '{k}'") if isinstance(v, dict) else v for k, v in d.items()}


def _opencv_matrix(v: dict, where: str):
    if v.get("type_id") != "opencv-matrix":
        return v
    try:
        return np.asarray(v["data"], float).reshape(int(v["rows"]), int(v["cols"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ProcamError(f"{where}: an opencv-matrix needs rows, cols and rows*cols numbers in data ({exc})") from None


def read_filestorage(path) -> dict:
    p = Path(path)
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's bindings raise SystemError around a parse error
        msg = str(exc.__cause__ or exc).strip().splitlines()
        raise ProcamError(f"{p}: not a file OpenCV's FileStorage can parse ({msg[-1] if msg else 'syntax'})") from None
    if not fs.isOpened():
        raise ProcamError(f"{p}: not a file OpenCV's FileStorage can open (YAML needs a '%YAML:1.0' first line)")
    out = {}
    root = fs.root()
    for key in root.keys():
        node = root.getNode(key)
        if node.isMap():
            mat = node.mat()  # an opencv-matrix; other maps carry nothing we read
            if mat is not None:
                out[key] = mat
        elif node.isSeq():
            out[key] = [node.at(i).real() if node.at(i).isReal() or node.at(i).isInt() else node.at(i).string()
                        for i in range(node.size())]
        elif node.isInt():
            out[key] = int(node.real())
        elif node.isReal():
            out[key] = node.real()
        elif node.isString():
            out[key] = node.string()
    fs.release()
    return out


_M_ASSIGN = re.compile(r"^\s*([A-Za-z_]\w*)\s*=\s*(.+?)\s*;?\s*(?:%.*)?$")


def read_bouguet(path) -> dict:
    """Numeric assignments of a Bouguet-style .m file (`fc_left = [ 1.0 ; 2.0 ];`, `alpha_c_left = 0.0;`).

    Lines that are not plain numbers or bracketed numbers (`R = rodrigues(om);`, comments) are skipped.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ProcamError(f"{p}: cannot read ({exc})") from None
    out = {}
    for line in text.splitlines():
        m = _M_ASSIGN.match(line)
        if not m:
            continue
        name, value = m.group(1), m.group(2).strip().rstrip(";").strip()
        if value.startswith("["):
            if not value.endswith("]"):
                continue
            body = value[1:-1]
            rows = [r for r in body.split(";") if r.strip()]
            try:
                mat = [[float(x) for x in r.replace(",", " ").split()] for r in rows]
            except ValueError:
                continue
            if not mat or any(len(r) != len(mat[0]) for r in mat):
                raise ProcamError(f"{p}: field '{name}' has rows of different lengths")
            out[name] = np.asarray(mat, float)
        else:
            try:
                out[name] = float(value)
            except ValueError:
                continue  # a function call or a string: not a number we need
    return out


# ---- checking ----------------------------------------------------------------------------------------------

def _pick(fields: dict, name: str):
    for alias in ALIASES[name]:
        if alias in fields:
            return alias, fields[alias]
    return None, None


def _array(value, where: str, shape_ok, what: str) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ProcamError(f"{where} must be {what} (numbers), got {str(value)[:60]!r}") from None
    if not shape_ok(a):
        raise ProcamError(f"{where} must be {what}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ProcamError(f"{where} holds a non-finite number (NaN or inf)")
    return a


def _intrinsics(a: np.ndarray, where: str) -> np.ndarray:
    K = a.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ProcamError(f"{where}: focal lengths K[0][0], K[1][1] must be > 0 px, got {K[0, 0]:g}, {K[1, 1]:g}")
    if abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[2, 2] - 1) > 1e-9:
        raise ProcamError(f"{where}: an intrinsic matrix has [0 0 1] as its last row and 0 below the diagonal")
    return K


def _size(fields: dict, name: str, where: str) -> tuple[int, int]:
    alias, v = _pick(fields, name)
    if alias is None:
        (wn, hn) = WIDTH_HEIGHT[name]
        w = next((fields[a] for a in wn if a in fields), None)
        h = next((fields[a] for a in hn if a in fields), None)
        if w is None or h is None:
            raise ProcamError(f"{where}: field '{name}' missing (or '{wn[0]}' and '{hn[0]}'): the "
                              f"{'image size' if name == 'cam_size' else 'projector resolution'} in pixels")
        v, alias = [w, h], f"{wn[0]}/{hn[0]}"
    a = _array(v, f"{where}: field '{alias}'", lambda a: a.size == 2, "[width, height]").ravel()
    if np.any(a != np.round(a)) or np.any(a < 8) or np.any(a > 65536):
        raise ProcamError(f"{where}: field '{alias}' must be whole pixel counts 8..65536, got {a.tolist()}")
    return int(a[0]), int(a[1])


def _device(fields, pre, where) -> Device:
    kname, dname = f"{pre}_K", f"{pre}_dist"
    alias, v = _pick(fields, kname)
    if alias is None:
        raise ProcamError(f"{where}: field '{kname}' missing (3x3 intrinsic matrix, px)")
    K = _intrinsics(_array(v, f"{where}: field '{alias}'", lambda a: a.size == 9, "a 3x3 matrix"),
                    f"{where}: field '{alias}'")
    alias, v = _pick(fields, dname)
    if alias is None:
        raise ProcamError(f"{where}: field '{dname}' missing (distortion k1 k2 p1 p2 [k3 ...]; zeros for none)")
    dist = _array(v, f"{where}: field '{alias}'", lambda a: a.size in (4, 5, 8, 12, 14),
                  "4, 5, 8, 12 or 14 distortion coefficients").ravel()
    if np.any(np.abs(dist) > 1e3):
        raise ProcamError(f"{where}: field '{alias}' has a coefficient over 1000: not a lens")
    size = _size(fields, f"{pre}_size", where)
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 * size[0] < cx < 1.5 * size[0] and -0.5 * size[1] < cy < 1.5 * size[1]):
        raise ProcamError(f"{where}: field '{kname}': principal point ({cx:g}, {cy:g}) px lies far outside the "
                          f"{size[0]}x{size[1]} image: wrong size or wrong matrix")
    return Device(K, dist, size)


def _pose(fields, where) -> tuple[np.ndarray, np.ndarray]:
    alias, v = _pick(fields, "R")
    if alias is not None:
        R = _array(v, f"{where}: field 'R'", lambda a: a.size == 9, "a 3x3 rotation matrix").reshape(3, 3)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise ProcamError(f"{where}: field 'R' is not a rotation (R R^T = I, det +1)")
    else:
        alias, v = _pick(fields, "om")
        if alias is None:
            raise ProcamError(f"{where}: field 'R' (3x3) or 'om' (Rodrigues vector) missing: the projector's rotation")
        om = _array(v, f"{where}: field '{alias}'", lambda a: a.size == 3, "a Rodrigues vector of 3 numbers")
        if np.linalg.norm(om) > 2 * math.pi:
            raise ProcamError(f"{where}: field '{alias}' turns by more than 2 pi: not a rotation vector")
        R = cv2.Rodrigues(om.reshape(3, 1))[0]
    alias, v = _pick(fields, "T")
    if alias is None:
        raise ProcamError(f"{where}: field 'T' missing (projector translation, mm: X_p = R X_c + T)")
    T = _array(v, f"{where}: field 'T'", lambda a: a.size == 3, "3 numbers (mm)").ravel()
    if not 1.0 <= np.linalg.norm(T) <= 1e5:
        raise ProcamError(f"{where}: field 'T' has length {np.linalg.norm(T):g} mm: the baseline must be 1 mm..100 m "
                          f"(T is in mm, not m)")
    return R, T


def from_fields(fields: dict, where: str = "procam", bouguet: bool = False) -> ProcamCalibration:
    """Check and assemble the fields one reader found; `bouguet` maps fc/cc/kc/alpha_c _left/_right first."""
    fields = dict(fields)
    if bouguet:
        fields.update(_from_bouguet(fields, where))
    fmt = fields.get("format")
    if fmt is not None and fmt != PROCAM_FORMAT:
        raise ProcamError(f"{where}: field 'format' is {fmt!r}, expected {PROCAM_FORMAT!r}")
    cam = _device(fields, "cam", where)
    proj = _device(fields, "proj", where)
    R, T = _pose(fields, where)
    report = fields.get("report") if isinstance(fields.get("report"), dict) else {}
    return ProcamCalibration(cam, proj, R, T, report, where)


def _from_bouguet(f: dict, where: str) -> dict:
    out = {}
    for side, pre in (("left", "cam"), ("right", "proj")):
        need = {n: f.get(f"{n}_{side}") for n in ("fc", "cc", "kc")}
        for n, v in need.items():
            if v is None:
                raise ProcamError(f"{where}: field '{n}_{side}' missing (Bouguet: {side} = "
                                  f"{'camera' if side == 'left' else 'projector'})")
        fc = _array(need["fc"], f"{where}: field 'fc_{side}'", lambda a: a.size == 2, "2 numbers [fx; fy]").ravel()
        cc = _array(need["cc"], f"{where}: field 'cc_{side}'", lambda a: a.size == 2, "2 numbers [cx; cy]").ravel()
        kc = _array(need["kc"], f"{where}: field 'kc_{side}'", lambda a: a.size in (4, 5), "4 or 5 numbers").ravel()
        alpha = f.get(f"alpha_c_{side}", 0.0)
        alpha = float(_array(alpha, f"{where}: field 'alpha_c_{side}'", lambda a: a.size == 1, "one number").ravel()[0])
        if not (fc[0] > 0 and fc[1] > 0):
            raise ProcamError(f"{where}: field 'fc_{side}' must be > 0 px, got {fc.tolist()}")
        # Bouguet's pixel convention (centre of the upper-left pixel at [0; 0]) is OpenCV's: no shift.
        out[f"{pre}_K"] = np.array([[fc[0], alpha * fc[0], cc[0]], [0, fc[1], cc[1]], [0, 0, 1]])
        out[f"{pre}_dist"] = kc
        if f"{pre}_size" not in f:
            for n in ("nx", "ny"):
                if f.get(f"{n}_{side}") is None:
                    raise ProcamError(f"{where}: field '{n}_{side}' missing (the {side} device's "
                                      f"{'width' if n == 'nx' else 'height'} in pixels)")
            out[f"{pre}_size"] = [f[f"nx_{side}"], f[f"ny_{side}"]]
    return out
