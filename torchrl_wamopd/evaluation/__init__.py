"""torchrl_wamopd.evaluation: exact-paired evaluation, small-sample statistics, reports.

Examples:
    >>> from torchrl_wamopd.evaluation import mcnemar_exact
    >>> mcnemar_exact([0, 0, 0], [1, 1, 0])
    0.5
"""

from torchrl_wamopd.evaluation.disagreement import OnPolicyDisagreement, on_policy_disagreement
from torchrl_wamopd.evaluation.paired import PairedResult, paired_evaluate, policy_fingerprint
from torchrl_wamopd.evaluation.plan_quality import PlanRecorder, plan_quality, plan_reliance
from torchrl_wamopd.evaluation.plan_strips import PlanStripRecorder, to_uint8_frames
from torchrl_wamopd.evaluation.plots import plot_plan_strip, plot_success_bars, save_figure
from torchrl_wamopd.evaluation.reliance import ABLATIONS, input_reliance
from torchrl_wamopd.evaluation.report import write_report
from torchrl_wamopd.evaluation.selection import (
    Candidate,
    SelectionRule,
    choose_noise_scale,
    select_checkpoint,
)
from torchrl_wamopd.evaluation.spec import PairedSpec
from torchrl_wamopd.evaluation.statistics import (
    binomial_cdf,
    binomial_two_sided_p,
    clopper_pearson,
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
    seed_mean_difference,
)

__all__ = [
    "ABLATIONS",
    "Candidate",
    "OnPolicyDisagreement",
    "PairedResult",
    "PairedSpec",
    "PlanRecorder",
    "PlanStripRecorder",
    "SelectionRule",
    "binomial_cdf",
    "binomial_two_sided_p",
    "choose_noise_scale",
    "clopper_pearson",
    "discordant_counts",
    "input_reliance",
    "mcnemar_exact",
    "on_policy_disagreement",
    "paired_bootstrap_ci",
    "paired_evaluate",
    "plan_quality",
    "plan_reliance",
    "plot_plan_strip",
    "plot_success_bars",
    "policy_fingerprint",
    "save_figure",
    "seed_mean_difference",
    "select_checkpoint",
    "to_uint8_frames",
    "write_report",
]
