"""Body-type benchmark (issue 24, "Measure it"): LiftNet on the same poses with other bodies,
on motion it never saw, and on detector-grade 2D.

    .venv/bin/python benchmarks/bodies.py --workdir=RUN [--workdir=RUN2 ...] [--bundled] \\
        --data=../shared/data/cmu_mocap17_dev.npz --split=val [--unseen-split=unseen] --out=DIR

Every model (`--workdir`: a LiftNet run; `--bundled`: the packaged model) lifts the same 3D
poses of `--split` (placed as `benchmarks/cameras.py` places them), re-targeted onto each body
type of `body_types()` (`data.bodies.retarget`: every bone keeps its direction, only its length
changes; the body stands on the floor it stood on), through two camera sets:
- `rig`: the four Human3.6M cameras (S1), every pose in each;
- `any`: `cameras.any_cameras` with the "any" rig's default distribution, 2 cameras per pose
  (fixed seed), the training distribution of the release preset.

Body types (lengths per bone, left and right equal):
- `own`: the poses' own skeletons (the reference of every ratio);
- `h36m`: Human3.6M's mean proportions (`skeleton.BONE_RATIO_PRIOR`) at the pose's own mean
  bone length (the population length);
- `hips_wide` / `hips_narrow`: `h36m` with the hip width x1.25 / x0.75;
- `shoulders_broad` / `shoulders_narrow`: the shoulder width x1.2 / x0.8;
- `torso_long` / `torso_short`: both spine bones x1.15 / x0.85;
- `limbs_long` / `limbs_short`: every arm and leg bone x1.15 / x0.85;
- `adult_1.50m` / `adult_1.95m`: `h36m` scaled to a stature of 1.50 m / 1.95 m (stature =
  (pelvis to head top along the spine + thigh + shin) / (1 - 0.039), the ankle height being
  0.039 of stature: Drillis & Contini's segment proportions, as in Winter, "Biomechanics and
  Motor Control of Human Movement", Fig. 4.1).

Unseen motion: `--make-holdout=OUT.npz` writes a copy of `--data` whose `UNSEEN_MOTION`
sequences (sitting, bending and ground motion: CMU 01_08 "climb, sit, dangle legs, lower self
to ground", 02_06 "bend over, scoop up", 02_10 "wash self"; 1,249 frames) have the split
`unseen`, so a twin trained on it (`--config.data.path=OUT.npz
--config.data.split.train=train`) never sees them; then `--data=OUT.npz
--unseen-split=unseen` scores them the same way on their own skeletons (`unseen_rig`,
`unseen_any`).

Per motion label (issue 33): `--make-holdout --holdout-labels` also moves `label_holdout_names`
to `unseen` (every second sequence by name of each label of `HELD_LABELS`, among the other
sources' clips); `--by-label` adds a row pair `unseen_<label>_rig` / `unseen_<label>_any` per
motion label (the file's per-sequence `label`) of the unseen split and of `--extra-unseen=NPZ`
(every sequence of another file: the DeepMimic clips that may only benchmark,
`benchmarks/more_motion.py --use=benchmark`); the pooled pair stays the split's alone.

Noise rows (the `own` rig pairs; the floor is the PA-MPJPE of the true depths on the noisy
rays, what a lift that back-projects the 2D it is given cannot beat): `noise5`, `noise10`
(isotropic N(0, sigma^2) px), `detector5` (per-joint std of
`keypoints.detector_noise_profile`, mean 5 px: wrists and ankles noisiest).

Confidences (`--noise-confidence`, for networks trained with `config.model.confidence_input`):
each noise row also carries per-joint confidences drawn by the training's model of them
(`keypoints.simulated_confidence` of each joint's displacement, fixed seed), and a row
`<noise>_conf1` beside it has the same 2D with confidence 1 everywhere (what the network does
when no confidence is known), and one more noise row, `outliers5` (`OUTLIER_ROWS`:
`detector5` with 5% of the joints far off), is added with its `_conf1`. A network without the
input ignores the confidences (each row and its `_conf1` equal).

Ratios: each row's PA-MPJPE over the same model's `own` row through the same cameras (the
noise and unseen rows: over `own` `rig`). Targets (issue 24): every body type within 1.05x;
`noise5` within 1.25x. Prints one JSON line per (model, row), a markdown table, and writes
`--out/bodies.json` and `--out/bodies.png` (PA-MPJPE ratio per body type and model).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/lifters.py

import lifters

from epoch_jax.data import bodies, cameras, mocap, render, synthetic
from epoch_jax.data.bodies import stature_mm  # (N, 16) -> (N,): the module docstring's stature
from epoch_jax.geometry import keypoints, normalization

_LIMB_BONES = (1, 2, 4, 5, 11, 12, 14, 15)
BODY_GROUP_SCALES = {
    "hips_wide": ("hip_width", 1.25),
    "hips_narrow": ("hip_width", 0.75),
    "shoulders_broad": ("shoulder_width", 1.2),
    "shoulders_narrow": ("shoulder_width", 0.8),
    "torso_long": ("torso", 1.15),
    "torso_short": ("torso", 0.85),
}
STATURES_MM = {"adult_1.50m": 1500.0, "adult_1.95m": 1950.0}
BODIES = (
    "own", "h36m", *BODY_GROUP_SCALES, "limbs_long", "limbs_short", *STATURES_MM,
)  # fmt: skip
CAMERA_SETS = ("rig", "any")
NOISE_ROWS = {"noise5": (5.0, False), "noise10": (10.0, False), "detector5": (5.0, True)}
CONF1_SUFFIX = "_conf1"  # a noise row with confidence 1 everywhere (`--noise-confidence`)
# `--noise-confidence` only: `detector5`'s 2D with outliers added, each joint with probability
# 0.05 moved by a further N(0, (0.3 s)^2) per axis, s the pose's 2D size
# (`normalization.pose_scale`): the training noise's outliers (`release`'s
# `noise_2d.outlier_std`) at 5x its rate, the kind of joint a confidence should flag.
# {name: (sigma px, per-joint profile, rate, std in s)}; sigma and profile name the base row.
OUTLIER_ROWS = {"outliers5": (5.0, True, 0.05, 0.3)}
UNSEEN_MOTION = ("cmu_01_08_iclone", "cmu_02_06_iclone", "cmu_02_10_iclone")
# Issue 33's per-label rows: the labels that the dev mocap has (almost) none of, held out of a
# twin by a rule fixed before any score (not picked by them): every second sequence by name of
# each label, among the clips of sources other than the dev character and the CMU subjects' own
# skeletons (those are CMU trials, held out by trial: `UNSEEN_MOTION`), so that half of each
# label still trains.
HELD_LABELS = ("sitting", "floor", "gesture", "daily")
_TRIAL_RIGS = ("base", "cmu_asfamc")
TARGET_BODY = 1.05
TARGET_NOISE5 = 1.25


def body_types(poses: np.ndarray) -> dict[str, np.ndarray]:
    """{body: (N, 16) bone lengths} for (N, 17, 3) poses (`BODIES`, module docstring)."""
    own = bodies.symmetric_lengths(synthetic.bone_lengths(poses))
    h36m = bodies.reference_lengths(own)
    out = {"own": own, "h36m": h36m}
    for name, (group, factor) in BODY_GROUP_SCALES.items():
        lengths = h36m.copy()
        lengths[:, list(bodies.BONE_GROUPS[group])] *= factor
        out[name] = lengths
    for name, factor in (("limbs_long", 1.15), ("limbs_short", 0.85)):
        lengths = h36m.copy()
        lengths[:, list(_LIMB_BONES)] *= factor
        out[name] = lengths
    for name, height in STATURES_MM.items():
        out[name] = h36m * (height / stature_mm(h36m))[:, None]
    return out


def cmu_trial(name: str) -> str | None:
    """The CMU trial ("01_08") of a sequence name of the dev npz (`cmu_01_08_iclone`) or of
    `benchmarks/more_motion.py` (`cmu_asfamc_01_08`: the same trial on its subject's own
    skeleton), else None."""
    match = re.fullmatch(r"cmu_(?:asfamc_)?(\d+_\d+)(?:_[a-z]+)?", name)
    return match.group(1) if match else None


def label_holdout_names(path: str) -> tuple[str, ...]:
    """The sequences of the mocap npz `path` that `--holdout-labels` holds out (`HELD_LABELS`'s
    rule): for each held label, the 2nd, 4th, ... sequence by name among those whose `rig` is
    not one of `_TRIAL_RIGS`. Empty for a file without labels."""
    mo = mocap.load_npz(path, None)
    if mo.label.size == 0 or mo.rig.size == 0:
        return ()
    names = []
    for label in HELD_LABELS:
        own = sorted(
            str(n)
            for n, lab, rig in zip(mo.seq_name, mo.label, mo.rig, strict=True)
            if lab == label and rig not in _TRIAL_RIGS
        )
        names += own[1::2]
    return tuple(names)


def write_motion_holdout(src: str, dst: str, names=UNSEEN_MOTION) -> int:
    """Copy the mocap npz `src` to `dst` with the sequences `names` in the split "unseen", and
    with them every other sequence of the same CMU trial (`cmu_trial`: the more-motion file
    holds 01_08, 02_06 and 02_10 again on their subjects' own skeletons, and a twin that
    trains on those has seen the unseen motion). Every other field as it is: the
    per-sequence labels, sources and licences that `benchmarks/more_motion.py` writes, which
    the label-balanced sampling reads. Returns the frames moved."""
    mo = mocap.load_npz(src, None)
    missing = set(names) - set(mo.seq_name.tolist())
    if missing:
        raise ValueError(f"--make-holdout: {src} has no sequence {sorted(missing)}")
    with np.load(src, allow_pickle=False) as data:
        fields = {key: data[key] for key in data.files}
    trials = {cmu_trial(n) for n in names} - {None}
    unseen = np.array(
        [n in names or cmu_trial(n) in trials for n in fields["seq_name"].tolist()], bool
    )
    fields["split"] = np.where(unseen, "unseen", fields["split"].astype(str))
    np.savez(dst, **fields)
    return int(np.sum(fields["seq_len"][unseen]))


def _through(poses: np.ndarray, which: str, seed: int) -> dict:
    if which == "rig":
        data = render.render(
            poses, cameras.h36m_rig("S1"), image_size=cameras.H36M_IMAGE_SIZE, pairing="rig"
        )
    else:
        repeated = np.repeat(poses, 2, axis=0)
        cfg = cameras.default_any_camera_config()
        cam, size = cameras.any_cameras(np.random.default_rng([seed, 7]), repeated, cfg)
        data = render.render(repeated, cam, image_size=size, pairing="paired")
    data.pop("drops")
    return data


def _noisy(rig: dict, sigma: float, detector: bool, rng: np.random.Generator) -> dict:
    row = dict(rig)
    std = sigma * (keypoints.detector_noise_profile()[None, :, None] if detector else 1.0)
    row["x2d"] = (rig["x2d"] + std * rng.standard_normal(rig["x2d"].shape)).astype(np.float32)
    return row


def build_rows(
    poses: np.ndarray,
    unseen: np.ndarray | None,
    seed: int = 0,
    noise_confidence: bool = False,
    unseen_by_label: dict[str, np.ndarray] | None = None,
) -> dict[str, dict]:
    """{row name: lifting data (x2d, y3d, cam, ...)}: `<body>_<cameras>`, the noise rows
    and, given `unseen` poses, `unseen_<cameras>`, then `unseen_<label>_<cameras>` for each
    label of `unseen_by_label` ({label: (N, 17, 3) poses}). Deterministic given `seed`. With
    `noise_confidence` the noise rows have a "conf" (N, 17) and `<noise>_conf1` rows follow
    them (module docstring, "Confidences")."""
    rows = {}
    for body, lengths in body_types(poses).items():
        shaped = bodies.reground(bodies.retarget(poses, lengths), poses)
        for which in CAMERA_SETS:
            rows[f"{body}_{which}"] = _through(shaped, which, seed)
    rng = np.random.default_rng([seed, 8])
    for name, (sigma, detector) in NOISE_ROWS.items():
        rows[name] = _noisy(rows["own_rig"], sigma, detector, rng)
        rows[name]["floor_pa_mpjpe"] = lifters.noisy_ray_floor(rows[name])
    if noise_confidence:
        rng = np.random.default_rng([seed, 10])  # the other rows' draws stay as they were
        for name, (sigma, detector, rate, out_std) in OUTLIER_ROWS.items():
            base = next(n for n, v in NOISE_ROWS.items() if v == (sigma, detector))
            row = {k: v for k, v in rows[base].items() if k != "floor_pa_mpjpe"}  # its 2D noise
            size = np.asarray(normalization.pose_scale(rows["own_rig"]["x2d"]))[:, None, None]
            picked = rng.random(row["x2d"].shape[:-1])[..., None] < rate
            jump = out_std * size * rng.standard_normal(row["x2d"].shape)
            row["x2d"] = (row["x2d"] + picked * jump).astype(np.float32)
            rows[name] = row | {"floor_pa_mpjpe": lifters.noisy_ray_floor(row)}
        confidence = jax.jit(keypoints.simulated_confidence)  # one program, not ~20 eager ops
        for i, name in enumerate([*NOISE_ROWS, *OUTLIER_ROWS]):
            row = rows.pop(name)  # re-inserted, so that each `_conf1` row follows its own
            key = jax.random.fold_in(jax.random.key(seed), 9 + i)
            conf = confidence(key, row["x2d"], rows["own_rig"]["x2d"])
            rows[name] = {**row, "conf": np.asarray(conf, np.float32)}
            plain = {k: v for k, v in row.items() if k != "floor_pa_mpjpe"}
            rows[f"{name}{CONF1_SUFFIX}"] = plain | {"conf": np.ones_like(rows[name]["conf"])}
    if unseen is not None:
        for which in CAMERA_SETS:
            rows[f"unseen_{which}"] = _through(unseen, which, seed)
    for label, labelled in (unseen_by_label or {}).items():
        for which in CAMERA_SETS:
            rows[f"unseen_{label}_{which}"] = _through(labelled, which, seed)
    return rows


def load_unseen(sources: list[tuple[str, str | None]], max_poses: int = 0):
    """(N, 17, 3) placed poses of every (npz, split) of `sources` (split None: all of that
    file), their (N,) motion labels ("" where a file has none) and the (N,) index into
    `sources` each came from."""
    loaded = [lifters.load_labelled_poses(path, split, max_poses) for path, split in sources]
    source = np.concatenate([np.full(len(p), i) for i, (p, _, _) in enumerate(loaded)])
    poses = np.concatenate([p for p, _, _ in loaded])
    return poses, np.concatenate([lab for _, _, lab in loaded]), source


def reference_row(name: str) -> str:
    """The row a row's ratio is taken against (module docstring)."""
    noise = name.removesuffix(CONF1_SUFFIX)
    if noise in NOISE_ROWS or noise in OUTLIER_ROWS or name.startswith("unseen_"):
        return "own_rig"
    return f"own_{name.rsplit('_', 1)[1]}"


def markdown_table(results: dict) -> str:
    models = list(results["models"])
    head = ["row", "pairs", *models]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, meta in results["rows"].items():
        cells = [name, str(meta["pairs"])]
        for m in models:
            r = results["models"][m][name]
            cell = f"{r['pa_mpjpe']:.1f} / {r['n_mpjpe']:.1f}"
            if not name.startswith("own_"):
                cell += f" ({r['ratio']:.2f}x)"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    floors = ", ".join(
        f"{n} {m['floor_pa_mpjpe']:.1f}"
        for n, m in results["rows"].items()
        if "floor_pa_mpjpe" in m
    )
    lines.append(
        "\nPA-MPJPE / N-MPJPE mm (PA-MPJPE ratio to the model's `own` row through the same "
        f"cameras; noise and unseen rows: to `own_rig`). Noisy-ray floors (PA-MPJPE): {floors}."
    )
    return "\n".join(lines)


def plot(path: str, results: dict) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    models = list(results["models"])
    names = [n for n in results["rows"] if not n.startswith("own_")]
    fig = Figure(figsize=(max(8.0, 0.45 * len(names)), 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(models), 1)
    x = np.arange(len(names))
    for i, m in enumerate(models):
        values = [results["models"][m][n]["ratio"] for n in names]
        ax.bar(x - 0.4 + (i + 0.5) * width, values, width, color=f"C{i % 10}", label=m)
    ax.axhline(1.0, color="k", linewidth=0.8)
    ax.axhline(TARGET_BODY, color="k", linestyle="--", linewidth=0.8)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=40, ha="right", fontsize=7)
    ax.set_ylabel("PA-MPJPE / own skeleton's")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(
        f"CMU {results['split']} poses ({results['num_poses']}) on other bodies", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    lifters.model_arguments(ap, "bodies.json and bodies.png")
    ap.add_argument("--unseen-split", default="", help="a split of motion held out of training")
    ap.add_argument("--make-holdout", default="", help="write the unseen-motion npz and exit")
    ap.add_argument(
        "--holdout-labels",
        action="store_true",
        help="--make-holdout also holds out label_holdout_names (per-label rows)",
    )
    ap.add_argument(
        "--extra-unseen", default="", help="an npz whose every sequence joins the unseen motion"
    )
    ap.add_argument("--by-label", action="store_true", help="unseen rows per motion label too")
    ap.add_argument(
        "--noise-confidence",
        action="store_true",
        help="the noise rows with simulated per-joint confidences, and <noise>_conf1 rows",
    )
    args = ap.parse_args(argv)
    if args.make_holdout:
        names = UNSEEN_MOTION + (label_holdout_names(args.data) if args.holdout_labels else ())
        frames = write_motion_holdout(args.data, args.make_holdout, names)
        out = {"holdout": args.make_holdout, "unseen_frames": frames, "unseen": list(names)}
        print(json.dumps(out))
        return out
    lifters.check_model_arguments(ap, args)
    t0 = time.perf_counter()
    models = lifters.load_models(args.workdir, args.bundled)
    poses, _ = lifters.load_poses(args.data, args.split, args.max_poses)
    unseen, by_label = None, None
    sources = [(args.data, args.unseen_split)] if args.unseen_split else []
    sources += [(args.extra_unseen, None)] if args.extra_unseen else []
    if sources:
        held, labels, source = load_unseen(sources, args.max_poses)
        if args.unseen_split:  # the pooled rows: the split alone, as they always were
            unseen = held[source == 0]
        if args.by_label:
            by_label = {lab: held[labels == lab] for lab in sorted(set(labels) - {""})}
    rows = build_rows(poses, unseen, args.seed, args.noise_confidence, by_label)
    results = {
        "data": str(args.data),
        "split": args.split,
        "unseen_split": args.unseen_split,
        "extra_unseen": args.extra_unseen,
        "noise_confidence": bool(args.noise_confidence),
        "num_poses": int(poses.shape[0]),
        "rows": {
            n: {"pairs": int(r["x2d"].shape[0])}
            | ({"floor_pa_mpjpe": r["floor_pa_mpjpe"]} if "floor_pa_mpjpe" in r else {})
            for n, r in rows.items()
        },
        "models": {},
    }
    for label, params, info in models:
        scores = {n: lifters.score_row(params, r, args.batch) for n, r in rows.items()}
        entry = {}
        for n, s in scores.items():
            ratio = s["pa_mpjpe"] / scores[reference_row(n)]["pa_mpjpe"]
            entry[n] = {k: round(v, 3) for k, v in s.items()} | {"ratio": round(ratio, 4)}
            print(json.dumps({"model": label, "row": n, **entry[n]}), flush=True)
        results["models"][label] = entry
        results.setdefault("model_info", {})[label] = info
    results["wall_s"] = round(time.perf_counter() - t0, 1)
    print(markdown_table(results))
    if args.out:
        lifters.write_results(args.out, "bodies", results, plot)
    return results


if __name__ == "__main__":
    from epoch_jax.runtime import cli  # one error boundary for every command (exit 2: bad input)

    cli.run_cli(main, prog="benchmarks/bodies.py")
