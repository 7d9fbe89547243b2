"""The FID a perfect generator would score on Table 2's evaluator: the floor under every generated row.

For each test clip, a real motion stands in for the generated one: a random training clip of the same family
(``any``: the data's own mix of feasible and defective variants, what a generator that matches the data scores), or
a random training clip of the same family *without* a defect label (``clean``: what a generator that never makes the
infeasible variants scores). FID against the test split (Table 2's reference; the same evaluator and frame cap),
mean and spread over ``--draws`` random draws. The difference between the two rows is the FID a RobotMDM must pay
for leaving the defective variants out (issue 16: is "FID within 10 % of MDM's" reachable for a generator that
tracks better because it leaves them out?). A third row, the clean test clips alone against the whole test split,
shows why the floor must keep the family mix: dropping clips changes the families' shares, which FID sees.

    python bench/fid_floor.py --dataset runs/full_local/dataset --out docs/bench/fid_floor_cpu.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robotmdm.learn.evaluation import metrics
from robotmdm.learn.evaluation.evaluator import load_evaluator
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json


def resampled_embeddings(
    test_families: list[str], train_families: np.ndarray, keep: np.ndarray, train_emb: np.ndarray, rng
) -> np.ndarray:
    """One stand-in per test clip: the embedding of a random training clip of its family among ``keep``, (n, e)."""
    rows = []
    for fam in test_families:
        pool = np.flatnonzero((train_families == fam) & keep)
        if pool.size == 0:
            raise InputError(f"family {fam!r}: no training clip to stand in for its test clips")
        rows.append(rng.choice(pool))
    return train_emb[np.array(rows)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (train and test splits, clip meta 'family')")
    ap.add_argument("--evaluator", default="checkpoints/evaluator.pt", help="Table 2's evaluator checkpoint")
    ap.add_argument("--draws", type=int, default=20, help="random draws per row (default 20)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first draw")
    ap.add_argument("--out", default="docs/bench/fid_floor_cpu.json", help="JSON output")
    args = ap.parse_args(argv)
    if args.draws < 2:
        raise InputError(f"--draws: {args.draws}, expected >= 2")
    t0 = time.perf_counter()
    ds = load_dataset(args.dataset)
    evaluator, _ = load_evaluator(args.evaluator, "cpu")
    test = [c for c in ds.split("test") if c.captions and c.meta.get("family")]
    train = [c for c in ds.split("train") if c.captions and c.meta.get("family")]
    if not test or not train:
        raise InputError(f"--dataset {args.dataset}: needs test and train clips with captions and a family")

    def embed(clips):  # embed_motions crops to the evaluator's max_frames, as Table 2 does
        return evaluator.embed_motions([np.asarray(c.features, np.float32) for c in clips])

    ref, train_emb = embed(test), embed(train)
    test_families = [c.meta["family"] for c in test]
    train_families = np.array([c.meta["family"] for c in train])
    clean = np.array([not c.meta.get("defects") for c in train])
    rows = {}
    for name, keep in (("any", np.ones_like(clean)), ("clean", clean)):
        draws = (np.random.default_rng(s) for s in range(args.seed, args.seed + args.draws))
        v = [metrics.fid(resampled_embeddings(test_families, train_families, keep, train_emb, g), ref) for g in draws]
        rows[name] = {"fid_mean": float(np.mean(v)), "fid_std": float(np.std(v)), "draws": v}
    test_clean = np.array([not c.meta.get("defects") for c in test])
    rows["clean test clips only"] = {"fid": metrics.fid(ref[test_clean], ref), "clips": int(test_clean.sum())}

    print(f"{'stand-in for each test clip':<48}{'FID vs test split':>20}")
    for name in ("any", "clean"):
        r = rows[name]
        print(f"{'random train clip, same family, ' + name:<48}{r['fid_mean']:>13.3f} +- {r['fid_std']:.3f}")
    print(f"{'(the clean test clips alone, family mix changed)':<48}{rows['clean test clips only']['fid']:>20.3f}")
    write_benchmark_json(
        args.out,
        "bench/fid_floor.py",
        {
            "dataset": args.dataset,
            "dataset_hash": str(ds.data_hash),
            "evaluator": args.evaluator,
            "test_clips": len(test),
            "test_defective_fraction": float(1 - test_clean.mean()),
            "train_clips": len(train),
            "train_defective_fraction": float(1 - clean.mean()),
            "seed": args.seed,
            "wall_s": time.perf_counter() - t0,
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "fid_floor"))
