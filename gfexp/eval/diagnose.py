"""`gfexp diagnose RUN [--split test] [--json]` (the command: diagnose_command.py): the first questions
to ask when a number looks wrong.

A falling loss is not learning. This command runs a trained planner over a split and reports what
the loss curve hides:

- **anchor choice** (anchor heads): how often each anchor is picked, top-1 agreement of the pick with
  the anchor nearest to the expert (the classification target), the agreement a constant pick of
  the most common target would get, and the spread of each anchor's score across inputs. A head
  whose scores do not depend on its input picks one anchor everywhere: it is reported collapsed;
- **plan spread**: the std across inputs of the plan's final position beside the expert's, which
  catches an input-blind regression head too;
- **map**: IoU per class beside the no-input prior (each cell's most common class over the train
  split), so a map that learned less than a constant says so;
- **per scenario kind**: EPDMS beside the baseline planners' on the same scenes, and the failure
  rate of each multiplicative sub-metric.

`diagnose(...)` returns a plain dict (the `--json` output); `verdicts` holds the findings in words.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from gfexp.data.contract import BEV_CLASSES
from gfexp.eval.diagnose_command import DEFAULT_BASELINES
from gfexp.eval.metrics import failure_rates, per_scenario
from gfexp.eval.miou import ConfusionMatrix

# A head is collapsed when its favourite anchor takes at least this share of the picks while being the
# target at most half as often, or when its scores barely move with the input.
COLLAPSE_PICK_SHARE = 0.5
COLLAPSE_SCORE_SPREAD = 0.05  # logits: std across inputs, mean over anchors


@dataclass
class Collected:
    """What one pass of a planner over a split leaves behind for the diagnosis."""

    plans: list[np.ndarray] = field(default_factory=list)  # [B, 8, 3] each
    experts: list[np.ndarray] = field(default_factory=list)
    picks: list[torch.Tensor] = field(default_factory=list)  # [B] chosen anchor
    nearest: list[torch.Tensor] = field(default_factory=list)  # [B] anchor nearest to the expert
    scores: list[torch.Tensor] = field(default_factory=list)  # [B, K]
    confusion: ConfusionMatrix = field(default_factory=ConfusionMatrix)


def collect(planner, dataset, *, batch_size: int = 16, device=torch.device("cpu")) -> Collected:
    """Run the planner over every sample, keeping plans, anchor picks, scores and the map confusion."""
    from gfexp.eval.commands import batches

    out = Collected()
    positive = getattr(planner.head, "positive_mode", None)
    with torch.no_grad():
        for feats, targs in batches(dataset, batch_size, desc="diagnosing"):
            res = planner(feats.to(device), build_map=True)
            out.plans.append(res.trajectory.double().cpu().numpy())
            out.experts.append(targs.trajectory.double().numpy())
            if res.scores is not None and positive is not None:
                out.picks.append(res.scores.argmax(-1).cpu())
                out.scores.append(res.scores.float().cpu())
                out.nearest.append(positive(targs.trajectory.to(device)).cpu())
            bev = res.bev_probs if res.bev_probs is not None else res.bev_logits
            if bev is not None:
                out.confusion.update(bev.cpu(), targs.bev_semantic)
    return out


def anchor_report(c: Collected) -> dict | None:
    """Anchor-choice histogram, agreement with the target anchor and score spread (None: no anchors)."""
    if not c.picks:
        return None
    picks, nearest, scores = torch.cat(c.picks), torch.cat(c.nearest), torch.cat(c.scores)
    k = scores.shape[1]
    hist = torch.bincount(picks, minlength=k)
    target_hist = torch.bincount(nearest, minlength=k)
    top = int(hist.argmax())
    n = len(picks)
    return {
        "samples": n, "anchors": k,
        "pick_histogram": hist.tolist(), "target_histogram": target_hist.tolist(),
        "top_anchor": top, "top_share": float(hist[top]) / n, "top_target_share": float(target_hist[top]) / n,
        "top1_agreement": float((picks == nearest).float().mean()),
        "constant_agreement": float(target_hist.max()) / n,  # always picking the most common target
        "score_spread": float(scores.std(0).mean()) if n > 1 else 0.0,
    }


def plan_spread(c: Collected) -> dict:
    """Std across inputs of the final (x, y): a plan that ignores its input has none."""
    plans, experts = np.concatenate(c.plans), np.concatenate(c.experts)
    l2 = np.linalg.norm(plans[:, :, :2] - experts[:, :, :2], axis=-1).mean()
    return {"plan_final_std_m": float(plans[:, -1, :2].std(0).mean()),
            "expert_final_std_m": float(experts[:, -1, :2].std(0).mean()), "l2_m": float(l2)}


def no_input_prior(train_dataset) -> np.ndarray:
    """[Hb, Wb] the most common class of each cell over the train split: the best map with no input."""
    counts = None
    for i in range(len(train_dataset)):
        bev = train_dataset[i][1].bev_semantic.numpy()
        onehot = np.eye(len(BEV_CLASSES), dtype=np.int32)[bev]  # [Hb, Wb, C]
        counts = onehot if counts is None else counts + onehot
    return counts.argmax(-1)


def prior_confusion(prior: np.ndarray, dataset) -> ConfusionMatrix:
    cm = ConfusionMatrix()
    for i in range(len(dataset)):
        cm.update(torch.as_tensor(prior)[None], dataset[i][1].bev_semantic[None])
    return cm


def map_report(c: Collected, prior_cm: ConfusionMatrix | None) -> dict | None:
    if c.confusion.counts.sum() == 0:
        return None
    out = {"miou": c.confusion.miou(), "iou": dict(zip(BEV_CLASSES, map(float, c.confusion.iou())))}
    if prior_cm is not None:
        out["prior_miou"] = prior_cm.miou()
        out["prior_iou"] = dict(zip(BEV_CLASSES, map(float, prior_cm.iou())))
    return out


def verdicts(anchors: dict | None, spread: dict, mapr: dict | None, scenarios: dict) -> list[str]:
    """The findings in words; empty when nothing looks wrong."""
    found = []
    if anchors is not None:
        a = anchors
        blind_pick = a["top_share"] >= COLLAPSE_PICK_SHARE and a["top_share"] > 2 * a["top_target_share"]
        if blind_pick or a["score_spread"] < COLLAPSE_SCORE_SPREAD:
            found.append(
                f"anchor head collapsed: anchor {a['top_anchor']} is picked for {a['top_share']:.0%} of samples "
                f"but is the target for {a['top_target_share']:.0%}; top-1 agreement {a['top1_agreement']:.0%} "
                f"(a constant pick gets {a['constant_agreement']:.0%}); score spread across inputs "
                f"{a['score_spread']:.3f}")
        elif a["top1_agreement"] <= a["constant_agreement"]:
            found.append(f"anchor scores no better than a constant: top-1 agreement {a['top1_agreement']:.0%} "
                         f"<= {a['constant_agreement']:.0%} for always picking the most common target")
    if spread["plan_final_std_m"] < 0.1 * spread["expert_final_std_m"]:
        found.append(f"plans ignore the input: final-pose spread {spread['plan_final_std_m']:.2f} m against the "
                     f"expert's {spread['expert_final_std_m']:.2f} m")
    if mapr is not None and "prior_miou" in mapr and not mapr["miou"] > mapr["prior_miou"]:
        found.append(f"map learned less than a constant: mIoU {mapr['miou']:.1%} <= {mapr['prior_miou']:.1%} "
                     "for each cell's most common training class")
    for name, per_kind in scenarios.get("baselines", {}).items():
        worse = [k for k, v in per_kind.items() if scenarios["planner"].get(k, np.inf) < v]
        if worse:
            found.append(f"below {name} on {', '.join(sorted(worse))}")
    return found


def scenario_report(rows, baseline_rows: dict[str, list]) -> dict:
    """EPDMS per scenario kind for the planner and each baseline, plus failure rates."""
    def epdms_by_kind(rs):
        return {k.split("/", 1)[1]: v for k, v in per_scenario(rs).items() if k.startswith("epdms/")}

    return {"planner": epdms_by_kind(rows),
            "baselines": {name: epdms_by_kind(rs) for name, rs in baseline_rows.items()},
            "failures": failure_rates(rows)}


def baseline_rows(names, dataset, train_dataset, exp_cfg) -> dict[str, list]:
    """Score each named baseline planner (the PLANNER registry) on the same scenes."""
    from gfexp.configbase import Component
    from gfexp.eval.commands import score_rows
    from gfexp.eval.planners import build_planner, plan_split

    out = {}
    for i, name in enumerate(names):
        planner = build_planner(Component(name=name), seed=exp_cfg.seed, eval_cfg=exp_cfg.eval,
                                key=f"--baselines[{i}]")
        planner.fit(train_dataset)
        out[name] = score_rows(exp_cfg, dataset, plan_split(planner, dataset, name=name))
    return out


def diagnose(exp_cfg, checkpoint, *, split: str = "test", baselines=DEFAULT_BASELINES,
             device: str | None = None) -> dict:
    """Every report of this module for one run on one split."""
    from gfexp.data import open_split
    from gfexp.eval.commands import load_planner, score_rows
    from gfexp.eval.pdm import aggregate

    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    dataset = open_split(exp_cfg.data, split)
    train_set = open_split(exp_cfg.data, "train")
    planner = load_planner(exp_cfg.model, checkpoint, dataset.preset, dev)
    c = collect(planner, dataset, device=dev)
    rows = score_rows(exp_cfg, dataset, np.concatenate(c.plans))
    prior_cm = prior_confusion(no_input_prior(train_set), dataset) if c.confusion.counts.sum() else None
    anchors, spread, mapr = anchor_report(c), plan_spread(c), map_report(c, prior_cm)
    scenarios = scenario_report(rows, baseline_rows(baselines, dataset, train_set, exp_cfg))
    agg = aggregate(rows)
    return {"split": split, "scenes": len(rows), "epdms": float(agg["epdms"]), "pdms": float(agg["pdms"]),
            "anchors": anchors, "plan": spread, "map": mapr, "scenarios": scenarios,
            "verdicts": verdicts(anchors, spread, mapr, scenarios)}


# ---- text -------------------------------------------------------------------------------------


def render(report: dict) -> str:
    lines = [f"{report['scenes']} {report['split']} scenes: EPDMS {100 * report['epdms']:.1f}, "
             f"PDMS {100 * report['pdms']:.1f}"]
    a = report["anchors"]
    if a is not None:
        lines += ["", "anchor choice (picked / target, per anchor):",
                  "  " + " ".join(f"{p}/{t}" for p, t in zip(a["pick_histogram"], a["target_histogram"])),
                  f"  top-1 agreement {a['top1_agreement']:.1%} (constant pick {a['constant_agreement']:.1%}), "
                  f"score spread across inputs {a['score_spread']:.3f}"]
    p = report["plan"]
    lines += ["", f"plan: L2 to the expert {p['l2_m']:.2f} m; final-pose spread {p['plan_final_std_m']:.2f} m "
                  f"(expert {p['expert_final_std_m']:.2f} m)"]
    m = report["map"]
    if m is not None:
        lines += ["", f"map IoU (ours / no-input prior): mIoU {m['miou']:.1%} / {m.get('prior_miou', np.nan):.1%}"]
        for cls in BEV_CLASSES:
            lines.append(f"  {cls:<14} {m['iou'][cls]:6.1%} / {m.get('prior_iou', {}).get(cls, np.nan):6.1%}")
    s = report["scenarios"]
    names = list(s["baselines"])
    lines += ["", "EPDMS per scenario kind: " + " / ".join(["ours", *names])]
    for kind, v in s["planner"].items():
        others = " / ".join(f"{100 * s['baselines'][n].get(kind, np.nan):.1f}" for n in names)
        lines.append(f"  {kind:<22} {100 * v:5.1f}" + (f" / {others}" if names else ""))
    lines += ["", "failure rate of the multiplicative sub-metrics: "
              + ", ".join(f"{k.split('/')[1]} {v:.0%}" for k, v in s["failures"].items())]
    lines += ["", "verdict:"] + [f"  - {v}" for v in report["verdicts"] or ["nothing looks wrong"]]
    return "\n".join(lines)
