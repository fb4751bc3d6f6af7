"""The ``tracking`` objective: no worse than its paper start, judged by true maxima."""

from __future__ import annotations


def test_tracking_no_worse_than_its_paper_start(tracking):
    sol = tracking.solution
    assert sol["design_seed"] == tracking.problem.spec.noise_seed
    assert tracking.validation["seed"] != sol["design_seed"]
    assert sol["objective"] <= sol["start_metric"]
    start_val = sol["paper_start"]["validation_x_inf"]
    assert tracking.validation["x_inf"] <= start_val
    stages = sol["stages"]
    assert stages[0]["kappa"] is None and len(stages) >= 2
    # the reported objective is the true maximum of the best stage meeting every limit
    assert sol["objective"] == min(st_["metric"] for st_ in stages if st_["feasible"])
