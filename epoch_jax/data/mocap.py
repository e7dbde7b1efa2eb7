"""Motion capture: the mocap npz format (DESIGN.md) on the H36M-17 skeleton.

npz format (`../shared/data/cmu_mocap17_dev.npz` is one; `save_npz` writes it):

    poses       (N, 17, 3) float32  mm, z-up right-handed world, floor near z = 0
    seq_start   (S,) int            sequence s is poses[seq_start[s] : seq_start[s] + seq_len[s]]
    seq_len     (S,) int
    seq_name    (S,) str
    subject     (S,) str
    split       (S,) str            e.g. "train" / "val"
    fps         (S,) float          optional (NaN when absent)
    source, license, performer, label, ... (S,) str   optional per-sequence metadata (ignored)
    joint_names (17,) str, parents (17,) int    optional; checked against skeleton.py

BVH files are read by `epoch_jax.data.bvh` (`bvh.load_bvh`), whose poses `save_npz` writes.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from epoch_jax.data.errors import (
    DatasetFormatError,
    DatasetNotFoundError,
    check_shape,
    nonfinite_frames,
    require_keys,
)
from epoch_jax.geometry import skeleton
from epoch_jax.runtime import fileio

log = logging.getLogger(__name__)

NPZ_REQUIRED_KEYS: tuple[str, ...] = (
    "poses",
    "seq_start",
    "seq_len",
    "seq_name",
    "subject",
    "split",
)
NPZ_LAYOUT = """\
<file>.npz (np.savez, no pickle) with
  poses (N, 17, 3) float32 mm, z-up world, H36M-17 joints in VideoPose3D order
  seq_start, seq_len (S,) int; seq_name, subject, split (S,) str; fps (S,) float (optional)
  joint_names (17,) str, parents (17,) int (optional)"""
NPZ_SOURCE = (
    "convert motion capture with epoch_jax.data.bvh.load_bvh and write it with "
    "epoch_jax.data.mocap.save_npz; the CMU Graphics Lab Motion Capture Database "
    "(http://mocap.cs.cmu.edu) is free for research and products (do not resell the data)"
)


@dataclasses.dataclass(frozen=True)
class MocapData:
    """Mocap sequences on the H36M-17 skeleton (host numpy).

    Attributes:
      poses: (N, 17, 3) float32 world mm, z up.
      seq_index: (N,) int64 index of each frame's sequence (into the per-sequence fields).
      seq_name, subject, split: (S,) str per sequence.
      seq_start, seq_len: (S,) int64: sequence s is poses[seq_start[s] : + seq_len[s]].
      fps: (S,) float32 (NaN if the file has none).
      path: the file read.
      dropped: frames removed while loading, by reason (e.g. {"nan": 3}); all zero if none.
      label: (S,) str motion label per sequence (locomotion, sitting, floor, sport, gesture,
        daily: `benchmarks/more_motion.py`), "" where the file has none.
      rig: (S,) str skeleton each sequence was converted from (`benchmarks/more_motion.py`:
        "base" for the dev character, "cmu_asfamc", ...), "" where the file has none.
    """

    poses: np.ndarray
    seq_index: np.ndarray
    seq_name: np.ndarray
    subject: np.ndarray
    split: np.ndarray
    seq_start: np.ndarray
    seq_len: np.ndarray
    fps: np.ndarray
    path: str = ""
    dropped: Mapping[str, int] = dataclasses.field(default_factory=dict)
    label: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, str))
    rig: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, str))

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def num_sequences(self) -> int:
        return int(self.seq_len.shape[0])

    def sequence(self, s: int) -> np.ndarray:
        """(seq_len[s], 17, 3) frames of sequence s."""
        start = int(self.seq_start[s])
        return self.poses[start : start + int(self.seq_len[s])]


def _as_str_array(a: np.ndarray, path, field: str) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "US":
        raise DatasetFormatError(path, field, f"expected strings, got dtype {a.dtype}")
    return a.astype(str)


def _as_int_array(a: np.ndarray, path, field: str) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "iu":
        raise DatasetFormatError(path, field, f"expected integers, got dtype {a.dtype}")
    return a.astype(np.int64)


# The split name meaning every sequence a model may train on (the release presets train on
# "all"), and the splits it leaves out: "heldout", the CMU subjects this project evaluates on
# and never trains on (benchmarks/mocap_to_npz.py); "benchmark", clips whose licence allows
# benchmarks only (benchmarks/more_motion.py --use=benchmark).
ALL_SPLIT = "all"
NOT_IN_ALL = ("heldout", "benchmark")


def load_npz(
    path: str | os.PathLike,
    split: str | Sequence[str] | None = None,
    *,
    nan_policy: str = "error",
) -> MocapData:
    """Read a mocap npz, validate it and keep the sequences of `split`.

    Args:
      path: the .npz file.
      split: a split name ("train"), several, None for every sequence, or "all" for every
        sequence a model may train on: all but the splits of `NOT_IN_ALL` (the subjects held
        out for evaluation, clips whose licence allows benchmarks only).
      nan_policy: "error" (default; "raise" is an alias): a non-finite coordinate is an
        error naming the file, the sequence and the frame; "drop": such frames are removed,
        counted in `MocapData.dropped["nan"]` and logged.
    Returns:
      MocapData with the kept sequences, re-indexed from 0 and contiguous.
    """
    if nan_policy not in ("error", "raise", "drop"):
        raise ValueError(f"nan_policy: expected 'error' or 'drop', got {nan_policy!r}")
    path = Path(path)
    if not path.is_file():
        raise DatasetNotFoundError("mocap npz", path, NPZ_LAYOUT, NPZ_SOURCE)
    raw = fileio.read_npz(path)  # every member read and CRC-checked, no pickles
    require_keys(raw, NPZ_REQUIRED_KEYS, path)

    poses = raw["poses"]
    check_shape(poses, (None, skeleton.NUM_JOINTS, 3), path, "poses")
    if poses.dtype.kind != "f":
        raise DatasetFormatError(path, "poses", f"expected floats (mm), got dtype {poses.dtype}")
    n = poses.shape[0]
    seq_start = _as_int_array(raw["seq_start"], path, "seq_start")
    check_shape(seq_start, (None,), path, "seq_start")
    s = seq_start.shape[0]
    seq_len = _as_int_array(raw["seq_len"], path, "seq_len")
    check_shape(seq_len, (s,), path, "seq_len")
    per_seq = {}
    for key in ("seq_name", "subject", "split"):
        per_seq[key] = _as_str_array(raw[key], path, key)
        check_shape(per_seq[key], (s,), path, key)
    label, rig = (_optional_str_field(raw, key, s, path) for key in ("label", "rig"))
    if "fps" in raw:
        fps = np.asarray(raw["fps"], np.float32)
        check_shape(fps, (s,), path, "fps")
    else:
        fps = np.full(s, np.nan, np.float32)
    if "units" in raw and str(raw["units"]) != "mm":
        raise DatasetFormatError(path, "units", f"expected 'mm', got {str(raw['units'])!r}")
    if "joint_names" in raw:
        names = tuple(_as_str_array(raw["joint_names"], path, "joint_names").tolist())
        if names != skeleton.JOINT_NAMES:
            raise DatasetFormatError(
                path,
                "joint_names",
                f"expected the H36M-17 order {skeleton.JOINT_NAMES}, got {names}",
            )
    if "parents" in raw:
        parents = tuple(_as_int_array(raw["parents"], path, "parents").tolist())
        if parents != skeleton.PARENTS:
            raise DatasetFormatError(path, "parents", f"expected {skeleton.PARENTS}, got {parents}")

    # Sequences must lie inside `poses` and not overlap.
    if np.any(seq_len < 0) or np.any(seq_start < 0) or np.any(seq_start + seq_len > n):
        bad = int(np.flatnonzero((seq_len < 0) | (seq_start < 0) | (seq_start + seq_len > n))[0])
        raise DatasetFormatError(
            path,
            "seq_start/seq_len",
            f"sequence {bad} ({str(per_seq['seq_name'][bad])!r}) spans frames "
            f"[{seq_start[bad]}, {seq_start[bad] + seq_len[bad]}) outside poses' {n} frames",
        )
    order = np.argsort(seq_start, kind="stable")
    ends = seq_start[order] + seq_len[order]
    overlap = np.flatnonzero(seq_start[order][1:] < ends[:-1])
    if overlap.size:
        a, b = order[overlap[0]], order[overlap[0] + 1]
        raise DatasetFormatError(
            path,
            "seq_start/seq_len",
            f"sequences {a} ({str(per_seq['seq_name'][a])!r}) and {b} "
            f"({str(per_seq['seq_name'][b])!r}) overlap",
        )

    if split is None:
        keep = np.arange(s)
    elif isinstance(split, str) and split == ALL_SPLIT:
        keep = np.flatnonzero(~np.isin(per_seq["split"], NOT_IN_ALL))
    else:
        wanted = [split] if isinstance(split, str) else list(split)
        available = sorted(set(per_seq["split"].tolist()))
        unknown = [w for w in wanted if w not in available]
        if unknown:
            raise DatasetFormatError(
                path, "split", f"no sequences with split {unknown}; the file has {available}"
            )
        keep = np.flatnonzero(np.isin(per_seq["split"], wanted))

    chunks, lens, dropped_nan = [], [], 0
    for i in keep:
        frames = np.asarray(poses[seq_start[i] : seq_start[i] + seq_len[i]], np.float32)
        bad = nonfinite_frames(frames)
        if bad.any():
            if nan_policy != "drop":
                raise DatasetFormatError(
                    path,
                    "poses",
                    f"{int(bad.sum())} frame(s) with NaN/inf coordinates in sequence {i} "
                    f"({str(per_seq['seq_name'][i])!r}), first at frame {int(np.argmax(bad))} of "
                    "the sequence (pass nan_policy='drop' to drop and count them)",
                )
            dropped_nan += int(bad.sum())
            frames = frames[~bad]
        chunks.append(frames)
        lens.append(frames.shape[0])
    if dropped_nan:
        log.warning("%s: dropped %d frame(s) with NaN/inf coordinates", path, dropped_nan)
    lens = np.asarray(lens, np.int64)
    starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
    poses_out = (
        np.concatenate(chunks).astype(np.float32)
        if chunks
        else np.zeros((0, skeleton.NUM_JOINTS, 3), np.float32)
    )
    return MocapData(
        poses=poses_out,
        seq_index=np.repeat(np.arange(len(keep), dtype=np.int64), lens),
        seq_name=per_seq["seq_name"][keep],
        subject=per_seq["subject"][keep],
        split=per_seq["split"][keep],
        seq_start=starts,
        seq_len=lens,
        fps=fps[keep],
        path=str(path),
        dropped={"nan": dropped_nan},
        label=label[keep],
        rig=rig[keep],
    )


def _optional_str_field(raw, key: str, s: int, path) -> np.ndarray:
    """(S,) str per-sequence field `key` of the npz, "" for each sequence where it has none."""
    if key not in raw:
        return np.full(s, "", dtype="<U1")
    values = _as_str_array(raw[key], path, key)
    check_shape(values, (s,), path, key)
    return values


def label_balanced_frames(
    data: MocapData,
    strength: float,
    max_repeat: int,
    subject_strength: float = 0.0,
    rig_strength: float = 0.0,
) -> tuple[np.ndarray, dict[str, int]]:
    """(M,) frame indices into `data.poses` that repeat each motion label's frames about
    (n_most / n_label) ** strength times (n: the label's frame count, n_most the largest's;
    rounded, at least 1, at most `max_repeat`), so that a few hundred frames of sitting are not
    lost among thousands of walking; and the repeat count per label. `strength` 0 keeps every
    frame once; 1 gives every label about the frames of the largest (within `max_repeat`).

    `subject_strength` > 0 multiplies in the same factor per performer (`data.subject`, over
    every rig that carries them) before the rounding, so that one performer's many trials do
    not outweigh the others'; `rig_strength` the same per skeleton (`data.rig`), so that one
    rig's proportions do not outweigh the others'. The counts are then per "label/subject/rig"
    (the parts switched on). Both 0: labels alone.
    """
    strengths = {
        "strength": strength,
        "subject_strength": subject_strength,
        "rig_strength": rig_strength,
    }
    for name, value in strengths.items():
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name}: expected a value in [0, 1], got {value}")
    frame_label = data.label[data.seq_index] if data.label.size else np.full(data.num_frames, "")
    if frame_label.size == 0:
        return np.arange(0), {}
    factor = _balance_factor(frame_label, strength)
    key = frame_label.astype(str)
    rig = data.rig if data.rig.size else np.full(data.subject.shape, "")
    for group, k in ((data.subject, subject_strength), (rig, rig_strength)):
        if k > 0.0:
            frame_group = group[data.seq_index].astype(str)
            factor = factor * _balance_factor(frame_group, k)
            key = np.char.add(np.char.add(key, "/"), frame_group)
    per_frame = np.clip(np.rint(factor), 1, max(1, int(max_repeat))).astype(np.int64)
    frames = np.repeat(np.arange(data.num_frames), per_frame)
    names, first = np.unique(key, return_index=True)
    return frames, {str(k): int(per_frame[i]) for k, i in zip(names, first, strict=True)}


def _balance_factor(group: np.ndarray, strength: float) -> np.ndarray:
    """(N,) float (n_most / n_group) ** strength for each of N items' group (unrounded)."""
    names, counts = np.unique(group, return_counts=True)
    return ((counts.max() / counts) ** strength)[np.searchsorted(names, group)]


def save_npz(
    path: str | os.PathLike,
    sequences: Sequence[np.ndarray],
    *,
    seq_name: Sequence[str],
    subject: Sequence[str],
    split: Sequence[str],
    fps: Sequence[float] | None = None,
    extra: Mapping[str, Sequence[str]] | None = None,
) -> None:
    """Write sequences of (T_s, 17, 3) mm poses in the mocap npz format (no pickle).

    `extra`: more per-sequence string fields ({name: S values}), e.g. source, license,
    performer, label (`benchmarks/more_motion.py`); `load_npz` ignores them.
    """
    sequences = [np.asarray(p, np.float32) for p in sequences]
    for i, p in enumerate(sequences):
        if p.ndim != 3 or p.shape[1:] != (skeleton.NUM_JOINTS, 3):
            raise ValueError(f"sequences[{i}]: expected shape (T, 17, 3), got {p.shape}")
    s = len(sequences)
    for name, values in (("seq_name", seq_name), ("subject", subject), ("split", split)):
        if len(values) != s:
            raise ValueError(f"{name}: expected {s} values (one per sequence), got {len(values)}")
    lens = np.array([p.shape[0] for p in sequences], np.int64)
    fields = {
        "poses": (
            np.concatenate(sequences) if s else np.zeros((0, skeleton.NUM_JOINTS, 3), np.float32)
        ),
        "seq_start": np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64),
        "seq_len": lens,
        "seq_name": np.asarray(seq_name, str),
        "subject": np.asarray(subject, str),
        "split": np.asarray(split, str),
        "joint_names": np.asarray(skeleton.JOINT_NAMES),
        "parents": np.asarray(skeleton.PARENTS, np.int64),
        "units": np.asarray("mm"),
    }
    if fps is not None:
        fields["fps"] = np.asarray(fps, np.float32)
    for name, values in (extra or {}).items():
        if name in fields:
            raise ValueError(f"extra: {name!r} is a field of the format itself")
        if len(values) != s:
            raise ValueError(
                f"extra[{name!r}]: expected {s} values (one per sequence), got {len(values)}"
            )
        fields[name] = np.asarray(values, str)
    np.savez(path, **fields)
