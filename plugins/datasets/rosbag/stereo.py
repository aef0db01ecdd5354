"""Stereo pairs from a bag: ``sensor_msgs/Image`` or ``CompressedImage`` with their ``CameraInfo``.

Topics: ``left_image_topic`` / ``right_image_topic``, else the image topics with ``left`` /
``right`` in their names. Each camera's ``CameraInfo`` is the one in the image topic's namespace
(``/stereo/left/image_raw`` -> ``/stereo/left/camera_info``); its ``K``, ``D``, ``R``, ``P`` become
the ``CameraModel`` as they are (ROS and OpenCV share the convention), the baseline is
``-P_right[0, 3] / P_right[0, 0]``, and the left camera's mounting ``vehicle_from_left`` is the
static TF from the base frame to the left image's ``frame_id`` (an optical frame: z forward).
Stereo is skipped, with a one-line note, when a part is missing.

Encodings: ``bayer_*8`` stay single-channel Bayer (``StereoRig.bayer``: ROS's ``bayer_rggb8`` is
OpenCV's ``BG`` pattern, as in cv_bridge), ``bgr8`` / ``rgb8`` become BGR, ``mono8`` grey BGR.
The images are rectified when every ``D`` is zero and ``R`` is the identity.

The texture pass reads images from files, so the pairs are extracted once to PNGs in a cache
directory keyed by the bag's files (size and modification time) and the topics.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from pfslam.errors import DataError
from pfslam.plugins.datasets.rosbag import bag as B
from pfslam.types import CameraModel, StereoRig, StereoStream

ROS_TO_CV_BAYER = {"bayer_rggb8": "BG", "bayer_bggr8": "RG", "bayer_gbrg8": "GR", "bayer_grbg8": "GB"}
CV_TO_ROS_BAYER = {v: k for k, v in ROS_TO_CV_BAYER.items()}
IMAGE_TYPES = (B.IMAGE, B.COMPRESSED_IMAGE)


def default_cache_dir() -> Path:
    env = os.environ.get("PFSLAM_CACHE_DIR")
    return (Path(env).expanduser() if env else Path("~/.cache/pfslam").expanduser()) / "rosbag"


def _side_topic(bag: B.Bag, side: str, named: str | None, key: str) -> str | None:
    if named:
        return bag.require(named, IMAGE_TYPES, key).name
    cands = [t for t in bag.of_type(*IMAGE_TYPES) if side in t.name.lower()]
    if len(cands) > 1:
        from pfslam.plugins.datasets.rosbag.dataset import say

        say(f"stereo: using {cands[0].name} of {len(cands)} {side} image topics (also: "
            f"{', '.join(t.name for t in cands[1:])}; set {key} to choose)")
    return cands[0].name if cands else None


def _info_topic(bag: B.Bag, image_topic: str) -> str | None:
    ns = image_topic.rsplit("/", 1)[0]
    infos = [t.name for t in bag.of_type(B.CAMERA_INFO) if t.name.rsplit("/", 1)[0] == ns]
    return infos[0] if infos else None


def camera_model(msg: Any) -> CameraModel:
    return CameraModel(
        width=int(msg.width), height=int(msg.height),
        K=np.asarray(B.field(msg, "k"), dtype=np.float64).reshape(3, 3),
        D=np.asarray(B.field(msg, "d"), dtype=np.float64).copy(),
        R=np.asarray(B.field(msg, "r"), dtype=np.float64).reshape(3, 3),
        P=np.asarray(B.field(msg, "p"), dtype=np.float64).reshape(3, 4),
        distortion_model=str(msg.distortion_model or "plumb_bob"),
    )


def decode(msg: Any, msgtype: str, where: str) -> tuple[np.ndarray, str | None]:
    """``(image, bayer)``: a 2D Bayer image with its OpenCV pattern, or a BGR image and None."""
    import cv2

    if msgtype == B.COMPRESSED_IMAGE:
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(where, f"cannot decode the compressed image (format {msg.format!r})")
        fmt = str(msg.format).split(";")[0].strip()
        if img.ndim == 2 and fmt in ROS_TO_CV_BAYER:
            return img, ROS_TO_CV_BAYER[fmt]
        if img.ndim == 2:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), None
        return img[:, :, :3], None
    enc = str(msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    ch = {"mono8": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}.get(enc, 1 if enc in ROS_TO_CV_BAYER else 0)
    if ch == 0:
        raise DataError(where, f"image encoding {enc!r} is not supported (8-bit mono, bgr, rgb or "
                        "bayer images)")
    if data.size < h * step or step < w * ch:
        raise DataError(where, f"image data has {data.size} bytes, expected {h} rows of {step}")
    img = data[:h * step].reshape(h, step)[:, :w * ch].reshape(h, w, ch) if ch > 1 else \
        data[:h * step].reshape(h, step)[:, :w]
    if enc in ROS_TO_CV_BAYER:
        return np.ascontiguousarray(img), ROS_TO_CV_BAYER[enc]
    if enc == "mono8":
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_GRAY2BGR), None
    if enc.startswith("rgb"):
        return np.ascontiguousarray(img[:, :, 2::-1]), None
    return np.ascontiguousarray(img[:, :, :3]), None


def _stamps(bag: B.Bag, topic: str) -> np.ndarray:
    return np.array([B.stamp_ns(m.header) for _, m in bag.messages(topic)], dtype=np.int64)


def _pairs(tl: np.ndarray, tr: np.ndarray, tol_ns: int) -> list[tuple[int, int]]:
    out = []
    if tr.shape[0] == 0:
        return out
    for i, t in enumerate(tl):
        j = int(np.searchsorted(tr, t))
        best = min((k for k in (j - 1, j) if 0 <= k < tr.shape[0]), key=lambda k: abs(int(tr[k]) - int(t)))
        if abs(int(tr[best]) - int(t)) <= tol_ns:
            out.append((i, best))
    return out


def _cache_key(bag: B.Bag, topics: tuple[str, str]) -> str:
    h = hashlib.sha256()
    files = [bag.path] if bag.path.is_file() else sorted(p for p in bag.path.iterdir() if p.is_file())
    for f in files:
        st = f.stat()
        h.update(f"{f.resolve()}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    h.update("|".join(topics).encode())
    return h.hexdigest()[:16]


def read_stereo(bag: B.Bag, p: Any, tree: Any, base: str,
                used: dict[str, str]) -> tuple[StereoStream, StereoRig] | None:
    from pfslam.plugins.datasets.rosbag.dataset import say

    lt = _side_topic(bag, "left", p.left_image_topic, "left_image_topic")
    rt = _side_topic(bag, "right", p.right_image_topic, "right_image_topic")
    if lt is None and rt is None:
        return None
    if lt is None or rt is None:
        say(f"stereo: only a {'left' if lt else 'right'} image topic ({lt or rt}); no stereo pairs")
        return None
    li, ri = _info_topic(bag, lt), _info_topic(bag, rt)
    if li is None or ri is None:
        say(f"stereo: no sensor_msgs/CameraInfo beside {lt if li is None else rt}; no stereo pairs")
        return None
    left_info = next((m for _, m in bag.messages(li)), None)
    right_info = next((m for _, m in bag.messages(ri)), None)
    if left_info is None or right_info is None:
        say(f"stereo: {li if left_info is None else ri} has no messages; no stereo pairs")
        return None
    left, right = camera_model(left_info), camera_model(right_info)
    fx = right.P[0, 0]
    baseline = float(-right.P[0, 3] / fx) if fx else 0.0
    if not baseline > 0.0:
        say(f"stereo: {ri}'s P gives no positive baseline (P[0,3] = {right.P[0, 3]:g}); no stereo pairs")
        return None
    cam_frame = B.frame(left_info.header.frame_id)
    vehicle_from_left = tree.lookup(base, cam_frame)
    if vehicle_from_left is None:
        say(f"stereo: no static TF from {base!r} to the left camera frame {cam_frame!r}; no stereo pairs")
        return None
    tl, tr = _stamps(bag, lt), _stamps(bag, rt)
    pairs = _pairs(tl, tr, int(round(p.stereo_sync_s * 1e9)))
    if not pairs:
        say(f"stereo: no left/right images within {p.stereo_sync_s:g} s of each other; no stereo pairs")
        return None
    used.update({"left_image": lt, "right_image": rt})
    cache = (Path(p.cache_dir).expanduser() if p.cache_dir else default_cache_dir()) / _cache_key(bag, (lt, rt))
    paths, bayer = _extract(bag, (lt, rt), pairs, tl, cache)
    rectified = bool(np.allclose(left.D, 0) and np.allclose(right.D, 0)
                     and np.allclose(left.R, np.eye(3)) and np.allclose(right.R, np.eye(3)))
    rig = StereoRig(left=left, right=right, baseline=baseline, vehicle_from_left=vehicle_from_left,
                    bayer=bayer, rectified=rectified)
    t = np.array([tl[i] for i, _ in pairs], dtype=np.int64)
    return StereoStream(t=t, left=paths[0], right=paths[1]), rig


def _extract(bag: B.Bag, topics: tuple[str, str], pairs: list[tuple[int, int]], tl: np.ndarray,
             cache: Path) -> tuple[tuple[list[Path], list[Path]], str | None]:
    """The paired images as PNG files under ``cache`` (written once; a finished extraction is
    marked by ``done.txt`` holding the Bayer pattern)."""
    import cv2

    names = [cache / "stereo_left", cache / "stereo_right"]
    out = ([names[0] / f"{int(tl[i])}.png" for i, _ in pairs],
           [names[1] / f"{int(tl[i])}.png" for i, _ in pairs])
    done = cache / "done.txt"
    if done.is_file():
        text = done.read_text().strip()
        return out, (text or None) if text != "none" else None
    for d in names:
        d.mkdir(parents=True, exist_ok=True)
    bayer: str | None = None
    for side, topic in enumerate(topics):
        want = {(l if side == 0 else r): k for k, (l, r) in enumerate(pairs)}
        msgtype = bag.topics[topic].msgtype
        for i, (_, msg) in enumerate(bag.messages(topic)):
            k = want.get(i)
            if k is None:
                continue
            img, pat = decode(msg, msgtype, f"{bag.path} [{topic} message {i}]")
            if side == 0:
                bayer = pat
            target = out[side][k]
            tmp = target.with_suffix(".tmp.png")
            if not cv2.imwrite(str(tmp), img):
                raise DataError(tmp, "cannot write the extracted image")
            os.replace(tmp, target)
    done.write_text(bayer or "none")
    return out, bayer
