"""Which calibration camera each keypoint camera is: one rule for every place keypoints meet a calibration.

1. An explicit map (``{keypoint camera: calibration camera}``, e.g. from ``--cameras``) is used as given;
   keypoint cameras it leaves out are matched by name.
2. Otherwise, when every keypoint camera has a calibration camera of the same name, names decide. Names
   are compared as given, then without case and punctuation (``cam01`` ~ ``cam_01``, Qualisys' names).
3. Otherwise, when both sides have the same number of cameras, they are paired in sorted order, as
   Pose2Sim does (``cam01_json`` ... with ``int_cam01_img`` ...). The sort is natural: the digits in a
   name compare as numbers (``cam2`` before ``cam10``).
4. Otherwise there is no safe pairing and `CameraPairingError` asks for an explicit map.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Sequence

from cellkit.core.errors import CellkitError

BY_NAME, SORTED_ORDER, EXPLICIT = "name", "sorted order", "explicit map"
ASK_FOR_MAP = "pair them with an explicit map (KP_NAME=CALIB_NAME,...)"


class CameraPairingError(CellkitError):
    """Keypoint cameras cannot be paired with calibration cameras (the message says which and why)."""


@dataclass(frozen=True)
class CameraPairing:
    """Keypoint camera -> calibration camera.

    Parameters
    ----------
    pairs : tuple of (str, str)
        (keypoint camera, calibration camera), in the keypoint cameras' order.
    method : str
        How the pairs were found: ``"name"``, ``"sorted order"`` or ``"explicit map"``.
    """

    pairs: tuple[tuple[str, str], ...]
    method: str

    @property
    def calibration_names(self) -> list[str]:
        """The calibration camera of each keypoint camera, in the keypoint cameras' order."""
        return [c for _, c in self.pairs]

    def describe(self) -> str:
        """One line for a user, e.g. ``cam01 -> int_cam01_img, cam02 -> int_cam02_img``."""
        return ", ".join(f"{k} -> {c}" for k, c in self.pairs)


def _squashed(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def _natural_key(name: str) -> list:
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", name) if part]


def _by_name(name: str, calibration: Sequence[str]) -> str | None:
    """The calibration camera called ``name``: as given, else the only one equal without case and punctuation."""
    if name in calibration:
        return name
    loose = [c for c in calibration if _squashed(c) == _squashed(name)]
    return loose[0] if len(loose) == 1 else None


def _listed(names: Sequence[str]) -> str:
    return ", ".join(names) if names else "none"


def parse_camera_map(text: str) -> dict[str, str]:
    """Read ``KP_NAME=CALIB_NAME,KP_NAME=CALIB_NAME,...`` into a dict.

    Parameters
    ----------
    text : str
        Comma-separated entries; spaces around names are ignored.

    Returns
    -------
    dict of str -> str
        Keypoint camera -> calibration camera, in the order given.

    Raises
    ------
    CameraPairingError
        An entry without exactly one ``=``, with an empty name, or a keypoint camera named twice.
    """
    out: dict[str, str] = {}
    entries = [e.strip() for e in str(text).split(",")]
    if not any(entries):
        raise CameraPairingError("the camera map is empty: expected KP_NAME=CALIB_NAME[,KP_NAME=CALIB_NAME...]")
    for entry in entries:
        parts = [p.strip() for p in entry.split("=")]
        if len(parts) != 2 or not all(parts):
            raise CameraPairingError(f"camera map entry {entry!r} is not KP_NAME=CALIB_NAME "
                                     "(expected e.g. cam01=int_cam01_img,cam02=int_cam02_img)")
        if parts[0] in out:
            raise CameraPairingError(f"camera map entry {entry!r}: keypoint camera {parts[0]!r} is mapped twice")
        out[parts[0]] = parts[1]
    return out


def pair_cameras(keypoint_cameras: Sequence[str], calibration_cameras: Sequence[str],
                 mapping: Mapping[str, str] | None = None) -> CameraPairing:
    """Pair keypoint cameras with calibration cameras (the module's rule).

    Parameters
    ----------
    keypoint_cameras : sequence of str
        Camera names of the keypoints (the folders of KP/<camera>/...), in the keypoints' order.
    calibration_cameras : sequence of str
        Camera names of the calibration.
    mapping : mapping of str -> str, optional
        Explicit pairs (keypoint camera -> calibration camera); cameras it leaves out go by name.

    Returns
    -------
    CameraPairing
        One calibration camera per keypoint camera, each used once.

    Raises
    ------
    CameraPairingError
        A map entry naming an unknown camera or reusing a calibration camera; names that do not match
        while the camera counts differ; a sorted-order pairing that contradicts a name both sides share.
    """
    kp, cal = list(keypoint_cameras), list(calibration_cameras)
    if mapping:
        for k, c in mapping.items():
            if k not in kp:
                raise CameraPairingError(f"camera map entry {k}={c}: {k!r} is not a keypoint camera "
                                         f"(keypoint cameras: {_listed(kp)})")
            if c not in cal:
                raise CameraPairingError(f"camera map entry {k}={c}: {c!r} is not a calibration camera "
                                         f"(calibration cameras: {_listed(cal)})")
        pairs = [(k, mapping.get(k) or _by_name(k, cal)) for k in kp]
        unmatched = [k for k, c in pairs if c is None]
        if unmatched:
            raise CameraPairingError(f"keypoint camera(s) {_listed(unmatched)} are not in the camera map and have "
                                     f"no calibration camera of the same name (calibration cameras: {_listed(cal)})")
        return _checked(pairs, EXPLICIT)
    named = [(k, _by_name(k, cal)) for k in kp]
    if all(c is not None for _, c in named):
        return _checked(named, BY_NAME)
    unmatched = [k for k, c in named if c is None]
    if len(kp) != len(cal):
        raise CameraPairingError(
            f"keypoint camera(s) {_listed(unmatched)} are not in the calibration and the counts differ "
            f"({len(kp)} keypoint cameras: {_listed(kp)}; {len(cal)} calibration cameras: {_listed(cal)}); "
            f"{ASK_FOR_MAP}")
    by_sort = dict(zip(sorted(kp, key=_natural_key), sorted(cal, key=_natural_key)))
    clash = [f"{k} -> {by_sort[k]}" for k, c in named if c is not None and by_sort[k] != c]
    if clash:
        raise CameraPairingError(
            f"pairing by sorted order would give {', '.join(clash)} although a calibration camera of the same "
            f"name exists (keypoint cameras: {_listed(kp)}; calibration cameras: {_listed(cal)}); {ASK_FOR_MAP}")
    return _checked([(k, by_sort[k]) for k in kp], SORTED_ORDER)


def _checked(pairs: list[tuple[str, str]], method: str) -> CameraPairing:
    seen: dict[str, str] = {}
    for k, c in pairs:
        if c in seen:
            raise CameraPairingError(f"keypoint cameras {seen[c]!r} and {k!r} would both be calibration camera "
                                     f"{c!r} ({method}); {ASK_FOR_MAP}")
        seen[c] = k
    return CameraPairing(tuple(pairs), method)
