"""Check that a shipped table's trained weights are bit-reproducible from its seed: train the
codec and the fusion net again exactly as ``build_table`` does (same seed, key split, plan
and setup) and compare the sha256 of the written ``weights.npz`` with the table's
``model_sha256``.

    python benchmarks/weights_repro.py            # the default table (about 4 min on 2 cores)

Exit status 0 when the digests match, 1 when they differ.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import jax

from scjax import ap_table
from scjax.perception import nn, training
from scjax.perception.build_table import BuildPlan
from scjax.perception.pipeline import Setup


def retrain(seed: int, plan: BuildPlan = BuildPlan(), setup: Setup = Setup()) -> str:
    """The sha256 of the weights ``build_table.build`` trains from ``seed``."""
    key = jax.random.PRNGKey(seed)
    k_data, _, k_codec, k_fusion, *_ = jax.random.split(key, 7)
    data = training.make_clean_set(k_data, plan.n_train_scenes, setup=setup, chunk=plan.chunk)
    pc, _ = training.train_codec(k_codec, data, steps=plan.codec_steps, batch=plan.batch,
                                 setup=setup, log=lambda m: None)
    pf, _ = training.train_fusion(k_fusion, data, steps=plan.fusion_steps, batch=plan.batch,
                                  setup=setup, log=lambda m: None)
    params = {**{"codec/" + k: v for k, v in pc.items()},
              **{"fusion/" + k: v for k, v in pf.items()}}
    with tempfile.TemporaryDirectory() as d:
        return nn.save_params(Path(d) / "weights.npz", params)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default="default")
    args = ap.parse_args(argv)
    prov = ap_table.load(args.table).provenance
    got = retrain(int(prov["seed"]))
    want = prov["model_sha256"]
    print(f"retrained from seed {prov['seed']}: {got}\nshipped {args.table}: {want}\n"
          + ("bit-identical" if got == want else "DIFFERENT"))
    return 0 if got == want else 1


if __name__ == "__main__":
    sys.exit(main())
