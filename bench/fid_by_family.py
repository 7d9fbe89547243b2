"""Where a generator's FID comes from: Table 2's FID split over the library's families.

Reads the embeddings that `robotmdm evaluate table2 ... --save-embeddings` writes beside its JSON
('<out>.embeddings.npz': the evaluator's embeddings of the test clips, their families, and per generated row
the motions of the first replication, in test-clip order) and, for each generated row and each family f:

- ``fid_if_real``: the FID with that family's generated embeddings replaced by the real clips' own (the
  family "fixed" by an oracle); ``share`` = (FID - fid_if_real) / FID, the part of the FID the family carries
  (shares need not sum to 1: the Frechet distance is not additive over subsets);
- ``mean_shift``: ||mu_gen,f - mu_real,f|| / the real embeddings' RMS spread about their global mean, i.e.
  how far the family's generated motions sit from its real ones, in units of the test set's scale;
- ``spread_ratio``: the generated embeddings' RMS spread about their family mean over the real ones'
  (< 1: the family's motions are less varied than the data's).

    python cli.py evaluate table2 ... --out runs/t2 --save-embeddings
    python bench/fid_by_family.py --embeddings runs/t2.embeddings.npz --out docs/bench/fid_by_family_cpu.json

With ``--dataset D`` (the dataset of the Table 2 run) a reference row ``real clean training clips`` gives each
family's mean shift of the train split's clips without a defect label, embedded by ``--evaluator`` the same way
(first ``max_frames`` frames): how far a generator that reproduced the feasible training clips exactly would sit;
and per generated row ``fid_clean_subset``, the FID over the test clips without a defect label only (the generated
motions of those clips' captions against those clips): Table 2's reference holds the library's defective variants
too, which a generator meant to avoid them is not asked to reproduce.

The FID here is of one replication (Table 2 averages R of them).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from robotmdm.learn.evaluation.metrics import fid
from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json


def read_embeddings(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(reference (n, d), family (n,) str, {row: generated (n, d)}) from a Table 2 embeddings file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            ref, fam = z["reference"], z["family"].astype(str)
            rows = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("motions/")}
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"{path}: not a Table 2 embeddings file (evaluate table2 --save-embeddings): {err}") from None
    if ref.ndim != 2 or fam.shape != (ref.shape[0],) or any(v.shape != ref.shape for v in rows.values()):
        raise InputError(f"{path}: reference {ref.shape}, family {fam.shape} and rows disagree in shape")
    if not rows:
        raise InputError(f"{path}: no generated rows")
    return ref, fam, rows


def rms_spread(emb: np.ndarray) -> float:
    """RMS distance of the rows of ``emb`` (n, d) from their mean."""
    return float(np.sqrt(((emb - emb.mean(0)) ** 2).sum(1).mean()))


def family_split(ref: np.ndarray, fam: np.ndarray, gen: np.ndarray, total: float) -> dict[str, dict[str, float]]:
    """Per family: fid_if_real, share, mean_shift, spread_ratio, clips (see the module docstring); ``total``: the
    FID of ``gen`` against ``ref``."""
    scale = rms_spread(ref)
    out = {}
    for f in sorted(set(fam)):
        m = fam == f
        fixed = gen.copy()
        fixed[m] = ref[m]
        f_real = fid(fixed, ref)
        out[f] = {
            "clips": int(m.sum()),
            "fid_if_real": f_real,
            "share": (total - f_real) / total if total > 0 else 0.0,
            "mean_shift": float(np.linalg.norm(gen[m].mean(0) - ref[m].mean(0))) / scale,
            "spread_ratio": rms_spread(gen[m]) / max(rms_spread(ref[m]), 1e-12),
        }
    return out


def clean_training_shift(ref: np.ndarray, fam: np.ndarray, dataset, evaluator: str) -> dict[str, dict]:
    """Per family of ``fam``: the mean shift (as in :func:`family_split`) of the clean training clips of ``dataset``
    (a loaded robot.dataset.Dataset; the evaluator crops them to its max_frames, as Table 2 does)."""
    from robotmdm.learn.evaluation.evaluator import load_evaluator

    model, _ = load_evaluator(evaluator, "cpu")
    train = dataset.split("train")
    scale = rms_spread(ref)
    out = {}
    for f in sorted(set(fam)):
        clips = [c for c in train if c.meta.get("family") == f]
        clean = [c.features for c in clips if not c.meta.get("defects")]
        if not clean:
            continue
        emb = model.embed_motions(clean)
        out[f] = {
            "clips": len(clean),
            "of": len(clips),
            "mean_shift": float(np.linalg.norm(emb.mean(0) - ref[fam == f].mean(0))) / scale,
        }
    return out


def clean_test_mask(fam: np.ndarray, dataset) -> np.ndarray:
    """(n,) bool: which test clips (in the embeddings' order, the test split of ``dataset``, a loaded
    robot.dataset.Dataset) carry no defect label; it must be the Table 2 run's dataset (its test families must match
    the embeddings' in order)."""
    test = dataset.split("test")
    families = np.array([c.meta.get("family", "") for c in test], dtype=str)
    if families.shape != fam.shape or not bool((families == fam).all()):
        raise InputError(f"{dataset.path}: its test split does not match the embeddings' test clips (not the run's)")
    return np.array([not c.meta.get("defects") for c in test], dtype=bool)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--embeddings", required=True, help="<out>.embeddings.npz of evaluate table2 --save-embeddings")
    ap.add_argument("--dataset", default=None, help="the Table 2 run's dataset: adds the clean training clips' row")
    ap.add_argument("--evaluator", default="checkpoints/evaluator.pt", help="with --dataset: the run's evaluator")
    ap.add_argument("--top", type=int, default=8, help="families per row in the printed table")
    ap.add_argument("--out", default=None, help="JSON path (default: beside the embeddings, .fid_by_family.json)")
    args = ap.parse_args()
    if args.top < 1:
        raise InputError(f"--top must be >= 1, got {args.top}")
    t0 = time.perf_counter()
    ref, fam, rows = read_embeddings(args.embeddings)
    doc: dict = {"benchmark": "bench/fid_by_family.py", "command": " ".join(sys.argv), "clips": int(ref.shape[0])}
    doc["rows"] = {}
    for name, gen in rows.items():
        total = fid(gen, ref)
        split = family_split(ref, fam, gen, total)
        spread_all = float(np.mean([v["spread_ratio"] for v in split.values()]))
        doc["rows"][name] = {"fid": total, "mean_spread_ratio": spread_all, "families": split}
        print(f"\n{name}: FID {total:.3f} (one replication), mean spread ratio {spread_all:.3f}")
        print("| family | clips | share of FID | FID if real | mean shift | spread ratio |")
        print("|---|---:|---:|---:|---:|---:|")
        for f, v in sorted(split.items(), key=lambda kv: -kv[1]["share"])[: args.top]:
            print(
                f"| {f or '(none)'} | {v['clips']} | {v['share']:.2f} | {v['fid_if_real']:.3f} | "
                f"{v['mean_shift']:.3f} | {v['spread_ratio']:.2f} |"
            )
    if args.dataset is not None:
        from robotmdm.robot.dataset import load_dataset

        dataset = load_dataset(args.dataset)
        clean = clean_test_mask(fam, dataset)
        print(f"\nFID over the {int(clean.sum())} test clips without a defect label (of {clean.size}):")
        for name, gen in rows.items():
            doc["rows"][name]["fid_clean_subset"] = fid(gen[clean], ref[clean])
            print(
                f"  {name:<24} {doc['rows'][name]['fid_clean_subset']:.3f} (all clips {doc['rows'][name]['fid']:.3f})"
            )
        doc["clean_test_clips"] = int(clean.sum())
        floor = clean_training_shift(ref, fam, dataset, args.evaluator)
        doc["real_clean_training_clips"] = floor
        worst = sorted(floor.items(), key=lambda kv: -kv[1]["mean_shift"])[: args.top]
        print("\nreal clean training clips (the floor), largest mean shifts:")
        print(", ".join(f"{f} {v['mean_shift']:.3f}" for f, v in worst))
    doc["wall_s"] = time.perf_counter() - t0
    out = args.out or str(Path(args.embeddings).with_suffix("")) + ".fid_by_family.json"
    atomic_write_json(out, doc)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "fid_by_family"))
