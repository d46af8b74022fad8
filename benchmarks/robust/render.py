"""A second, independent camera simulation for the SLAM benchmarks (issue 11). Pure: no I/O, no clock.

Shares nothing with ``tellonav.sim`` (render, sensor, textures, encode): markers are OpenCV's own
images (``cv2.aruco.generateImageMarker``, any dictionary), the lens is OpenCV's full model
(k1 k2 p1 p2 k3, principal point anywhere) and every picture is made by INVERSE mapping: each
sub-pixel sample of the sensor is undistorted once per lens (``cv2.undistortPoints`` to convergence,
checked by re-projecting with ``cv2.projectPoints``), its ray followed into the scene and the
marker's cell it lands in read exactly, so the edges are as sharp as the sampling makes them.

Steps per frame (``render_linear``): ``sub_frames`` poses along the path over the exposure (motion
blur); per pose the room (floor, walls, ceiling: seeded noise textures) at one ray per pixel, and every
marker in view at ``supersample`` x ``supersample`` rays per pixel inside its projected bounding box,
area-averaged. Then ``expose``: a Gaussian optical PSF on the linear image, exposure, shot and read
noise (seeded Generator), gamma, 8 bits. ``Storage`` (``encode_decode``): lossless, H.264 (libx264 via
PyAV, another preset and GOP than the project's encoder) or MPEG-4 Part 2 (PyAV ``mpeg4``).

Frames: ``world`` z up; ``world_T_cam`` 4x4 (optical: x right, y down, z forward); ``marker`` x right,
y up along the printed image, z out of its face, corners TL TR BR BL as OpenCV's.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import cv2
import numpy as np

_ZERO = np.zeros(3)
INK = 0.04  # reflectance of the black print
PAPER = 0.85  # ... and of the white paper


@dataclass(frozen=True)
class Lens:
    """Pinhole intrinsics (px) and OpenCV distortion (k1, k2, p1, p2, k3) of a ``width`` x ``height`` sensor."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def opencv(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV's camera matrix and distortion vector."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], float), np.asarray(self.dist, float)

    def project(self, cam_points: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) of camera-frame points (N, 3), by ``cv2.projectPoints``."""
        px, _ = cv2.projectPoints(np.asarray(cam_points, float).reshape(-1, 1, 3), _ZERO, _ZERO, *self.opencv())
        return px.reshape(-1, 2)


@dataclass(frozen=True)
class Sensor:
    """What happens between the scene and the 8-bit picture. Pixels, seconds, electrons."""

    supersample: int = 4  # rays per pixel side on markers
    sub_frames: int = 1  # poses averaged over the exposure (motion blur); 1 = none
    exposure_s: float = 0.008
    psf_sigma_px: float = 0.6  # Gaussian optical blur
    gain: float = 1.0  # exposure: linear reflectance times this before clipping
    full_well_e: float = 4000.0  # electrons at full scale (shot noise)
    read_noise_e: float = 6.0
    gamma: float = 2.2

    def __post_init__(self) -> None:
        if self.supersample < 1 or self.sub_frames < 1 or self.exposure_s < 0 or self.psf_sigma_px < 0:
            raise ValueError(f"bad sensor {self}")


@dataclass(frozen=True)
class Marker:
    """A printed marker: ``size_m`` black edge to edge, a white quiet zone of ``quiet_cells`` cells round it."""

    marker_id: int
    size_m: float
    world_T_marker: np.ndarray  # 4x4
    dictionary: str = "DICT_7X7_100"
    quiet_cells: float = 1.0

    def cells(self) -> np.ndarray:
        """The marker's cells (cells x cells, border included): 0 black, 1 white, from OpenCV."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        n = int(d.markerSize) + 2
        return (cv2.aruco.generateImageMarker(d, self.marker_id, n, borderBits=1) > 127).astype(np.float32)

    def corners_marker(self) -> np.ndarray:
        h = self.size_m / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class Room:
    """An axis-aligned box [x0, x1] x [y0, y1] x [0, height] with a noise texture on every face."""

    x0: float
    x1: float
    y0: float
    y1: float
    height: float = 2.6
    texel_m: float = 0.004
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Scene:
    room: Room
    markers: tuple[Marker, ...]
    textures: tuple[np.ndarray, ...] = field(default=())  # one per face, from ``room_textures``


def room_textures(room: Room) -> tuple[np.ndarray, ...]:
    """Six float32 reflectance textures (floor, ceiling, x0, x1, y0, y1 walls): seeded noise at two scales
    plus a few straight seams (floorboards, tiles), so the room is not a flat grey."""
    rng = np.random.default_rng(room.seed)
    sizes = [
        (room.x1 - room.x0, room.y1 - room.y0),
        (room.x1 - room.x0, room.y1 - room.y0),
        (room.y1 - room.y0, room.height),
        (room.y1 - room.y0, room.height),
        (room.x1 - room.x0, room.height),
        (room.x1 - room.x0, room.height),
    ]
    out = []
    for k, (a, b) in enumerate(sizes):
        w, h = max(8, int(a / room.texel_m)), max(8, int(b / room.texel_m))
        fine = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.5)
        coarse = cv2.resize(rng.normal(0, 1, (max(2, h // 60), max(2, w // 60))).astype(np.float32), (w, h))
        base = 0.45 if k == 0 else 0.6
        tex = base + 0.08 * fine / max(1e-6, float(fine.std())) + 0.06 * coarse
        pitch = int(rng.integers(40, 90))  # seams every 16-36 cm
        tex[:, ::pitch] *= 0.7
        out.append(np.clip(tex, 0.05, 0.95).astype(np.float32))
    return tuple(out)


def make_scene(room: Room, markers: Sequence[Marker]) -> Scene:
    return Scene(room, tuple(markers), room_textures(room))


@dataclass(frozen=True, eq=False)
class RayMap:
    """Undistorted normalised coordinates (x/z, y/z) of every pixel centre and of every sub-pixel sample."""

    lens: Lens
    supersample: int
    centres: np.ndarray  # (H, W, 2) float64
    samples: np.ndarray  # (H * s, W * s, 2) float32; sample (r, c) lies in pixel (r // s, c // s)
    max_error_px: float  # worst re-projection error of the inverse (checked)


def _undistort(lens: Lens, px: np.ndarray) -> np.ndarray:
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    n = cv2.undistortPoints(px.reshape(-1, 1, 2), *lens.opencv(), criteria=crit).reshape(-1, 2)
    return n


def ray_map(lens: Lens, supersample: int) -> RayMap:
    """Every ray the lens sees, inverted once; ValueError when the inverse does not re-project within
    0.01 px (a distortion so strong the model folds over inside the picture)."""
    s = supersample
    off = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(lens.width)[:, None] + off[None, :]).reshape(-1)
    ys = (np.arange(lens.height)[:, None] + off[None, :]).reshape(-1)
    gx, gy = np.meshgrid(xs, ys)
    px = np.stack([gx, gy], axis=-1).reshape(-1, 2)
    samples = _undistort(lens, px)
    err = 0.0
    check = np.arange(0, px.shape[0], 7)
    reproj = lens.project(np.column_stack([samples[check], np.ones(check.size)]))
    err = float(np.max(np.linalg.norm(reproj - px[check], axis=1)))
    cx, cy = np.meshgrid(np.arange(lens.width, dtype=np.float64), np.arange(lens.height, dtype=np.float64))
    centres = _undistort(lens, np.stack([cx, cy], axis=-1).reshape(-1, 2))
    if err > 0.01:
        raise ValueError(f"lens {lens}: the undistortion does not converge in the picture ({err:.3f} px)")
    return RayMap(
        lens,
        s,
        centres.reshape(lens.height, lens.width, 2),
        samples.reshape(lens.height * s, lens.width * s, 2).astype(np.float32),
        err,
    )


def _room_radiance(scene: Scene, rays: RayMap, world_T_cam: np.ndarray) -> np.ndarray:
    """The room (H, W) float32: nearest face hit, its texture bilinearly sampled, at one ray per 2 x 2
    pixels and scaled up (the room is texture, not geometry anything measures; markers are exact)."""
    room = scene.room
    n = rays.centres[::2, ::2]
    h, w = n.shape[:2]
    d_cam = np.concatenate([n, np.ones((h, w, 1))], axis=2)
    R, c = world_T_cam[:3, :3], world_T_cam[:3, 3]
    d = d_cam @ R.T  # (H, W, 3) world directions
    best_t = np.full((h, w), np.inf)
    out = np.zeros((h, w), np.float32)
    faces = [  # axis, plane value, texture index, the two in-plane axes and their origins
        (2, 0.0, 0, (0, 1), (room.x0, room.y0)),
        (2, room.height, 1, (0, 1), (room.x0, room.y0)),
        (0, room.x0, 2, (1, 2), (room.y0, 0.0)),
        (0, room.x1, 3, (1, 2), (room.y0, 0.0)),
        (1, room.y0, 4, (0, 2), (room.x0, 0.0)),
        (1, room.y1, 5, (0, 2), (room.x0, 0.0)),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, value, k, (a, b), (oa, ob) in faces:
            t = (value - c[axis]) / d[..., axis]
            t = np.where(t > 1e-6, t, np.inf)
            closer = t < best_t
            if not closer.any():
                continue
            pa = c[a] + t * d[..., a]
            pb = c[b] + t * d[..., b]
            tex = scene.textures[k]
            mx = ((pa - oa) / room.texel_m).astype(np.float32)
            my = ((pb - ob) / room.texel_m).astype(np.float32)
            mx = np.where(closer, mx, 0).astype(np.float32)
            my = np.where(closer, my, 0).astype(np.float32)
            val = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            out = np.where(closer, val, out)
            best_t = np.where(closer, t, best_t)
    full = cv2.resize(out, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(full[: rays.centres.shape[0], : rays.centres.shape[1]])


def _marker_box(lens: Lens, cam_T_marker: np.ndarray, half: float) -> tuple[int, int, int, int] | None:
    """Pixel box (x0, y0, x1, y1), exclusive ends, of the marker's outline with its quiet zone; None if not in view."""
    k = np.linspace(-half, half, 24)
    outline = np.concatenate(
        [np.column_stack([k, np.full_like(k, s)]) for s in (-half, half)]
        + [np.column_stack([np.full_like(k, s), k]) for s in (-half, half)]
    )
    pts = outline @ cam_T_marker[:3, :2].T + cam_T_marker[:3, 3]
    if np.any(pts[:, 2] < 0.05):
        return None
    px = lens.project(pts)
    x0, y0 = np.floor(px.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, lens.width), min(y1, lens.height)
    if x1 <= x0 or y1 <= y0:
        return None
    return int(x0), int(y0), int(x1), int(y1)


def _marker_at(nrm: np.ndarray, Hinv: np.ndarray, marker: Marker, bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance and class (0 ink, 1 paper, 2 not on the marker: the room) at normalised image points
    (..., 2) on the marker whose plane maps to them by ``H = Hinv^-1`` (marker x, y -> image)."""
    n_cells = bits.shape[0]
    cell = marker.size_m / n_cells
    half_q = marker.size_m / 2 + marker.quiet_cells * cell
    q = nrm @ Hinv[:, :2].T + Hinv[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = q[..., 0] / q[..., 2]
        v = q[..., 1] / q[..., 2]
    on = (q[..., 2] > 0) & (np.abs(u) < half_q) & (np.abs(v) < half_q)
    col = np.floor((u + marker.size_m / 2) / cell)
    row = np.floor((marker.size_m / 2 - v) / cell)
    in_marker = on & (col >= 0) & (col < n_cells) & (row >= 0) & (row < n_cells)
    ci = np.clip(np.nan_to_num(col), 0, n_cells - 1).astype(np.intp)
    ri = np.clip(np.nan_to_num(row), 0, n_cells - 1).astype(np.intp)
    white = np.where(in_marker, bits[ri, ci], 1.0)
    cls = np.where(on, white, 2.0)
    return INK + (PAPER - INK) * white, cls


def _render_pose(
    scene: Scene, cells: Sequence[np.ndarray], rays: RayMap, world_T_cam: np.ndarray, room: np.ndarray
) -> np.ndarray:
    """One pose's linear picture. Each marker: one ray per pixel classifies ink / paper / room; a pixel
    whose 3 x 3 neighbourhood is all one class lies inside that class (cells are convex) and takes its
    value; every other pixel is area-averaged over ``supersample`` x ``supersample`` rays."""
    img = room.copy()
    cam_T_world = np.linalg.inv(world_T_cam)
    s = rays.supersample
    h_img, w_img = img.shape
    grid = rays.samples.reshape(h_img, s, w_img, s, 2)
    for marker, bits in zip(scene.markers, cells, strict=True):
        cam_T_marker = cam_T_world @ marker.world_T_marker
        if cam_T_marker[:3, 2] @ cam_T_marker[:3, 3] >= 0:  # seen from behind (or edge-on)
            continue
        half_q = marker.size_m / 2 + marker.quiet_cells * marker.size_m / bits.shape[0]
        box = _marker_box(rays.lens, cam_T_marker, half_q)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        H = np.column_stack([cam_T_marker[:3, 0], cam_T_marker[:3, 1], cam_T_marker[:3, 3]])
        Hinv = np.linalg.inv(H)
        val, cls = _marker_at(rays.centres[y0:y1, x0:x1], Hinv, marker, bits)
        if not (cls < 2).any():
            continue
        c8 = cls.astype(np.uint8)
        mixed = cv2.dilate(c8, np.ones((3, 3), np.uint8)) != cv2.erode(c8, np.ones((3, 3), np.uint8))
        patch = img[y0:y1, x0:x1]
        out = np.where(cls < 2, val, patch).astype(np.float32)
        ys, xs = np.nonzero(mixed)
        if ys.size:
            sub = grid[ys + y0, :, xs + x0, :].astype(np.float64)  # (N, s, s, 2)
            sval, scls = _marker_at(sub, Hinv, marker, bits)
            sval = np.where(scls < 2, sval, patch[ys, xs][:, None, None])
            out[ys, xs] = sval.mean(axis=(1, 2))
        img[y0:y1, x0:x1] = out
    return img


def render_linear(scene: Scene, rays: RayMap, world_T_cam_sub: Sequence[np.ndarray]) -> np.ndarray:
    """Linear reflectance (H, W) float32 averaged over the exposure's poses (motion blur of the markers;
    the room, texture nothing measures, is drawn once from the middle pose)."""
    cells = [m.cells() for m in scene.markers]
    room = _room_radiance(scene, rays, world_T_cam_sub[len(world_T_cam_sub) // 2])
    acc = np.zeros((rays.lens.height, rays.lens.width), np.float64)
    for T in world_T_cam_sub:
        acc += _render_pose(scene, cells, rays, T, room)
    return (acc / len(world_T_cam_sub)).astype(np.float32)


def expose(linear: np.ndarray, sensor: Sensor, rng: np.random.Generator) -> np.ndarray:
    """Optical blur, exposure, shot and read noise, gamma: the 8-bit gray picture (H, W) uint8."""
    img = linear
    if sensor.psf_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sensor.psf_sigma_px)
    e = np.clip(img * sensor.gain, 0.0, 1.0) * sensor.full_well_e
    e = e + rng.normal(0.0, 1.0, e.shape) * np.sqrt(e + sensor.read_noise_e**2)
    v = np.clip(e / sensor.full_well_e, 0.0, 1.0) ** (1.0 / sensor.gamma)
    return np.round(255.0 * v).astype(np.uint8)


@dataclass(frozen=True)
class Storage:
    """How frames are stored: ``lossless`` (PNG's content), ``h264`` (libx264) or ``mpeg4`` (Part 2)."""

    codec: str = "h264"
    bitrate_bps: int = 2_000_000
    gop: int = 45
    fps: float = 30.0

    def __post_init__(self) -> None:
        if self.codec not in ("lossless", "h264", "mpeg4"):
            raise ValueError(f"codec {self.codec!r}")


class Codec:
    """Frames through ``storage`` and back: ``push`` a gray frame, get the frames decoded so far (in
    order; the encoder may hold a few back), ``flush`` the rest at the end. One out per one in."""

    def __init__(self, storage: Storage) -> None:
        self.storage = storage
        self._enc: Any = None  # av's codec contexts (untyped attributes)
        self._dec: Any = None
        self._n = 0

    def _open(self, w: int, h: int) -> None:
        import av

        st = self.storage
        name = "libx264" if st.codec == "h264" else "mpeg4"
        ctx: Any = av.CodecContext.create(name, "w")
        ctx.width, ctx.height = w, h
        ctx.pix_fmt = "yuv420p"
        rate = Fraction(st.fps).limit_denominator(1001)
        ctx.framerate = rate
        ctx.time_base = 1 / rate
        ctx.bit_rate = st.bitrate_bps
        ctx.gop_size = st.gop
        ctx.max_b_frames = 0
        ctx.thread_count = 1
        if st.codec == "h264":  # not the project's ultrafast/zerolatency: another encoder's decisions
            ctx.options = {"preset": "veryfast", "x264-params": "bframes=0:rc-lookahead=10"}
        self._enc = ctx
        dec = av.CodecContext.create("h264" if st.codec == "h264" else "mpeg4", "r")
        dec.thread_count = 1
        self._dec = dec

    def _decode(self, packets) -> list[np.ndarray]:
        out = []
        for packet in packets:
            out += [f.to_ndarray(format="gray") for f in self._dec.decode(packet)]
        return out

    def push(self, img: np.ndarray) -> list[np.ndarray]:
        if self.storage.codec == "lossless":
            return [img]
        import av

        if self._enc is None:
            self._open(img.shape[1], img.shape[0])
        yuv = np.concatenate([img, np.full((img.shape[0] // 2, img.shape[1]), 128, np.uint8)])
        frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts = self._n
        self._n += 1
        return self._decode(self._enc.encode(frame))

    def flush(self) -> list[np.ndarray]:
        if self._enc is None:
            return []
        out = self._decode(self._enc.encode(None))
        out += [f.to_ndarray(format="gray") for f in self._dec.decode(None)]
        self._enc = None
        return out


def encode_decode(frames: Iterable[np.ndarray], storage: Storage) -> Iterator[np.ndarray]:
    """The gray frames as they come back out of ``storage``, in order (lazily)."""
    codec = Codec(storage)
    for img in frames:
        yield from codec.push(img)
    yield from codec.flush()


def true_corners_px(lens: Lens, world_T_cam: np.ndarray, marker: Marker) -> np.ndarray | None:
    """The marker's four corners (4, 2) projected through the lens, or None when behind the camera."""
    cam = np.linalg.inv(world_T_cam) @ marker.world_T_marker
    pts = marker.corners_marker() @ cam[:3, :3].T + cam[:3, 3]
    if np.any(pts[:, 2] <= 0):
        return None
    return lens.project(pts)
