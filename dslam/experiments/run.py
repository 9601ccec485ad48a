"""One filter run end to end: config -> data -> jit-compiled scan -> metrics -> files.

Shared by ``dslam run``, ``dslam eval``, sweeps and the figure scripts. The steps live in
:mod:`dslam.pipeline` (below :mod:`dslam.learn`, which runs them too); their names stay
importable from here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from dslam.io import check_output_dir
from dslam.pipeline.execute import (  # noqa: F401
    check_finite,
    compile_filter,
    enable_x64_if_needed,
    execute,
    prepare_stream,
    to_jax_steps,
)
from dslam.pipeline.load import load_data  # noqa: F401
from dslam.pipeline.outputs import write_outputs
from dslam.pipeline.summary import (  # noqa: F401
    SUMMARY_ROWS,
    final_map,
    format_summary,
    map_to_truth_by_id,
    summarize,
)


def run_config(cfg, out_dir=None, spec: Optional[str] = None, model=None, log=print) -> dict:
    """Everything ``dslam run`` does; returns the summary dict."""
    out_dir = check_output_dir(
        Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name,
        "--out" if out_dir is not None else "output folder (output.root/name)",
    )
    seq = load_data(cfg, spec)
    log(
        f"[dslam] {seq.name}: {seq.steps.num_steps} steps, up to {seq.steps.max_obs} observations per step, "
        f"{int(seq.steps.z_mask.sum())} observations; compiling ({cfg.filter.dtype}) ..."
    )
    result, runtime_s, compile_s = execute(cfg, seq, model=model)
    summary = summarize(seq, result, runtime_s, compile_s, assoc_mode=cfg.assoc.mode)
    write_outputs(out_dir, cfg, seq, result, summary, plots=cfg.output.plots)
    log(format_summary(summary))
    log(
        f"[dslam] wrote {out_dir}/ (summary.json, trajectory.npz, trajectory.tum, config.yaml{', map.png' if cfg.output.plots else ''})"
    )
    return summary
