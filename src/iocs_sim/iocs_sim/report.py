"""``iocs reproduce``: run the paper's experiments, then write the figures, report.md and report.json.

This module only orchestrates: the numbers come from :mod:`iocs_sim.experiments`, the verdicts
from :mod:`iocs_sim.claims`, the figures from :mod:`iocs_sim.report_figures` and the documents from
:mod:`iocs_sim.report_document`, all from the results of this one run; the safety section's numbers
come from :mod:`iocs_sim.safety_experiment`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from iocs_sim.experiments import (
    ReproduceConfig,
    Reproduction,
    experiment_a,
    experiment_b,
    experiment_c,
    experiment_s,
    progress_steps,
)
from iocs_sim.report_document import write_report
from iocs_sim.report_figures import draw_figures

EXPERIMENTS = {'A': experiment_a, 'B': experiment_b, 'C': experiment_c, 'safety': experiment_s}


def _advance(bar: Any, label: str, done_before: int) -> Callable[[int], None]:
    """A progress callback of one experiment: ``k`` steps of it done -> the bar at ``done_before + k``."""
    def advance(k: int) -> None:
        bar.set_postfix_str(label)
        bar.n = done_before + k
        bar.refresh()
    return advance


def reproduce(output: str | Path, config_dir: str | Path, quick: bool = False, workers: int = 2,
              rounds_c: int | None = None, show: Callable[[str], None] | None = None,
              rounds_safety: int | None = None) -> Path:
    """Run experiments A, B, C and the safety table, write report.md, report.json and the figures into ``output``."""
    from tqdm import tqdm

    cfg = ReproduceConfig(Path(config_dir), workers=workers)
    if quick:
        cfg = cfg.quick()
    if rounds_c is not None:
        cfg = dataclasses.replace(cfg, rounds_c=rounds_c)
    if rounds_safety is not None:
        cfg = dataclasses.replace(cfg, rounds_safety=rounds_safety)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    steps = progress_steps(cfg)
    timings: dict[str, float] = {}
    results: dict[str, Any] = {}
    with tqdm(total=sum(steps.values()) + 1, desc='reproduce', unit='step') as bar:  # + 1: the figures
        done = 0
        for label, experiment in EXPERIMENTS.items():
            bar.set_postfix_str(label)
            start = time.monotonic()
            results[label] = experiment(cfg, _advance(bar, label, done))
            timings[label] = time.monotonic() - start
            done += steps[label]
        rep = Reproduction(cfg, results['A'], results['B'], results['C'], results['safety'])
        start = time.monotonic()
        bar.set_postfix_str('figures')
        figures = draw_figures(out, rep)
        bar.update(1)
        timings['figures'] = time.monotonic() - start
    path = write_report(out, rep, figures, timings, quick)
    if show:
        show(f'wrote {path}, report.json and {len(figures)} figures')
    return path
