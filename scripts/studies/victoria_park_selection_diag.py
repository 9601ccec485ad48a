"""Why the held-out innovation NLL chose badly on Victoria Park: truth-free diagnostics per candidate.

    DSLAM_DATA=../shared/datasets python scripts/studies/victoria_park_selection_diag.py \
        [--only KEY ...] [--out /tmp/vp/diag.json]

For every row of ``scripts/studies/victoria_park_report.py`` (the untrained configs and the
trained candidates of ``results/victoria_park_variants/``) one whole run of
``victoria_park/full``, and over the held-out part (steps >= the validation start, the last
30 %) the observation decisions, Rule 2's score (docs/victoria_park.md), the innovation NLL
per update (the first rule's score), the
score with every unused observation of a mapped landmark charged (``dslam.learn.calibrate.
robust_score``), the NLL split into its NIS part and its log-determinant part, the NIS
distribution and the innovations in metres and degrees. **Nothing here reads the batch
reference** (the rows are loaded with ``data.reference``-free metrics only): these are the
numbers a selection rule may use. Output: a JSON file (aggregate numbers) and a table on stdout.
Resumable: rows already in ``--out`` are not rerun.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import victoria_park_report as vpr  # noqa: E402


def out_as_result(out):
    """A stand-in with ``.out`` for :func:`victoria_park_report.rule2_score`."""

    class _R:
        pass

    r = _R()
    r.out = out
    return r


def diag(out, val_start: int, gate: float) -> dict:
    """Truth-free statistics of one run's StepOutputs over the steps >= ``val_start``."""
    from dslam.filter.state import DECISION_NAMES, NEW, NONE, UPDATE

    dec = np.asarray(out.decision)
    T = dec.shape[0]
    held = (np.arange(T) >= val_start)[:, None] & np.ones_like(dec, bool)
    nll = np.asarray(out.innov_nll, np.float64)
    nis = np.asarray(out.nis, np.float64)
    innov = np.asarray(out.innov, np.float64)
    d = {"counts": {}}
    for code, name in enumerate(DECISION_NAMES):
        if code == NONE:
            continue
        d["counts"][name] = int(((dec == code) & held).sum())
    upd = (dec == UPDATE) & held
    counted = (dec != NONE) & (dec != NEW) & held
    n_upd, n_all = int(upd.sum()), int(counted.sum())
    logdet = nll - 0.5 * nis
    charge = 0.5 * gate + logdet[upd].mean()
    d["nll_per_update"] = float(nll[upd].mean())
    d["rule2_score"] = vpr.rule2_score(out_as_result(out), val_start)
    d["charged_score"] = float((nll[upd].sum() + (n_all - n_upd) * charge) / max(n_all, 1))
    d["unused_fraction"] = (n_all - n_upd) / max(n_all, 1)
    d["half_nis_mean"] = float(0.5 * nis[upd].mean())
    d["logdet_part_mean"] = float(logdet[upd].mean())
    q = np.quantile(nis[upd], [0.5, 0.9, 0.99])
    d["nis_mean"], d["nis_median"], d["nis_p90"], d["nis_p99"], d["nis_max"] = (
        float(nis[upd].mean()),
        float(q[0]),
        float(q[1]),
        float(q[2]),
        float(nis[upd].max()),
    )
    d["frac_nis_over_gate"] = float((nis[upd] > gate).mean())
    srt = np.sort(0.5 * nis[upd])[::-1]
    d["share_half_nis_top1pct"] = float(srt[: max(1, n_upd // 100)].sum() / srt.sum())
    d["innov_range_rms_m"] = float(np.sqrt((innov[..., 0][upd] ** 2).mean()))
    d["innov_bearing_rms_deg"] = float(np.degrees(np.sqrt((innov[..., 1][upd] ** 2).mean())))
    # the whole log (the filter from the start): NLL per update over every step
    upd_all = dec == UPDATE
    d["nll_per_update_whole_log"] = float(nll[upd_all].mean())
    d["updates_whole_log"] = int(upd_all.sum())
    return d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="results/victoria_park_variants")
    ap.add_argument("--only", nargs="*", default=None, help="row keys (U0-U3 untrained, candidate keys)")
    ap.add_argument("--out", default="/tmp/vp/diag.json")
    args = ap.parse_args(argv)
    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, execute, load_data
    from dslam.learn.setup import split_points

    learned = load_config(vpr.LEARNED)
    enable_x64_if_needed(learned)
    seq = load_data(learned)
    seq = seq._replace(reference=None) if hasattr(seq, "_replace") else seq
    _, val_start, _ = split_points(
        seq.steps.num_steps, learned.train.train_fraction, learned.train.val_fraction, learned.train.test_fraction
    )
    rows = [(f"U{i}", lab, cfgp, ov, None) for i, (lab, cfgp, ov) in enumerate(vpr.UNTRAINED)]
    for key, lab, _ in vpr.CANDIDATES:
        ck = Path(args.runs) / key / "checkpoint.eqx"
        if ck.is_file():
            rows.append((key, lab, vpr.LEARNED, vpr.overrides_of(key), ck))
    outp = Path(args.out)
    done = json.loads(outp.read_text()) if outp.is_file() else {}
    for key, lab, cfgp, ov, ck in rows:
        if (key in done and "rule2_score" in done[key]) or (args.only is not None and key not in args.only):
            continue
        cfg = load_config(cfgp, list(ov) + ["output.plots=false"])
        model = None
        if ck is not None:
            from dslam.learn.train import eval_model

            model = eval_model(cfg, ck)[0]
        res, rt, ct = execute(cfg, seq, model=model)
        d = diag(res.out, val_start, cfg.assoc.gate)
        d["label"] = lab
        done[key] = d
        outp.parent.mkdir(parents=True, exist_ok=True)
        tmp = outp.with_suffix(".tmp")
        tmp.write_text(json.dumps(done, indent=1))
        tmp.replace(outp)
        print(
            f"[diag] {key}: Rule 2 {d['rule2_score']:.4f}; counts {d['counts']} NLL/upd {d['nll_per_update']:.3f} "
            f"charged {d['charged_score']:.3f} "
            f"(half NIS {d['half_nis_mean']:.3f} + logdet {d['logdet_part_mean']:.3f}) NIS mean {d['nis_mean']:.2f} "
            f"median {d['nis_median']:.2f} p99 {d['nis_p99']:.1f} max {d['nis_max']:.0f}; innov rms "
            f"{d['innov_range_rms_m']:.3f} m {d['innov_bearing_rms_deg']:.3f} deg [{ct:.0f} s compile]",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
