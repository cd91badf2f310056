"""`sgpose eval` as a step: one unit per results file, scored as bop_toolkit scores it."""

from __future__ import annotations

import json
from pathlib import Path

from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.bop.io import BopDataset
from sgpose_cli.bop.names import obj_label
from sgpose_cli.pipeline.common import StepContext, StepRun, resolve_objs
from sgpose_cli.steps.config import save_run_config
from sgpose_cli.steps.engine import Unit


def run_eval(ctx: StepContext, dataset: Path, results_path: Path, split: str = "test",
             targets_path: Path | None = None, objs: list[str] | None = None,
             out: Path | None = None) -> StepRun:
    """Score a results CSV; outputs: the summary document (`doc`: scores, or the dry run's
    plan) and the dataset's object labels by id (`labels`)."""
    from sgpose_cli.metrics.evaluate import evaluate, summary_json, write_reports

    ds = BopDataset(dataset)
    names = dataset_obj_names(ds)
    obj_ids = resolve_objs(objs or [], names) or None
    out = Path(out or ctx.workspace / "eval" / results_path.stem)
    label = {v: k for k, v in names.items()}
    holder: dict = {}

    def run() -> dict:
        res = evaluate(dataset, split, results_path, targets_path, obj_ids)
        for w in res["warnings"]:
            ctx.log(f"warning: {results_path}: {w}")
        paths = write_reports(res, out, {o: obj_label(o, label) for o in res["per_object"]})
        holder["doc"] = {**summary_json(res), "reports": paths}
        return {"summary": res["summary"], "reports": paths}

    unit = Unit(name=results_path.stem,
                params={"dataset": str(ds.root.resolve()), "split": split,
                        "targets": str(targets_path), "objects": obj_ids},
                inputs=[results_path] + ([targets_path] if targets_path else []),
                outputs=[out / "summary.json"], run=run)
    res = ctx.engine("eval").run([unit])[0]
    if res.status == "done":
        save_run_config(ctx.workspace, "eval", {**unit.params, "results": str(results_path)})
    if ctx.dry_run:
        doc = {"step": "eval", "status": "dry-run", "unit": res.unit, "plan": res.status,
               "reason": res.reason}
    elif res.status == "skipped":
        doc = {**json.loads((out / "summary.json").read_text()), "status": "skipped"}
    else:
        doc = {**holder["doc"], "status": "ok"}
    return StepRun([res], {"doc": doc, "labels": label})
