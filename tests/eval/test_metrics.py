from types import SimpleNamespace

import pytest

from gfexp.config import load_experiment
from gfexp.errors import UserError
from gfexp.eval.metrics import extra_metrics
from gfexp.registry import METRIC


def _row(kind, epdms, pdms, nc=1.0, dac=1.0, ddc=1.0, tlc=1.0):
    return SimpleNamespace(scenario=kind, epdms=epdms, pdms=pdms, nc=nc, dac=dac, ddc=ddc, tlc=tlc)


ROWS = [_row("merge", 0.9, 0.8), _row("merge", 0.5, 0.6, nc=0.5), _row("overtake", 0.0, 0.0, dac=0.0)]


def test_per_scenario_means_and_counts():
    out = METRIC.get("per_scenario")(ROWS)
    assert out == {"epdms/merge": pytest.approx(0.7), "pdms/merge": pytest.approx(0.7), "scenes/merge": 2.0,
                   "epdms/overtake": 0.0, "pdms/overtake": 0.0, "scenes/overtake": 1.0}


def test_failure_rates_count_scenes_below_one():
    out = extra_metrics(["failures"], ROWS)
    assert out == {"fail/nc": pytest.approx(1 / 3), "fail/dac": pytest.approx(1 / 3), "fail/ddc": 0.0,
                   "fail/tlc": 0.0}


def test_unknown_metric_names_the_key_before_launch():
    with pytest.raises(UserError, match=r"eval\.metrics\[1\].*per_scenario"):
        load_experiment({"eval": {"metrics": ["failures", "ttc_histogram"]}})
