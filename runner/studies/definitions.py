"""The named studies of ``mbappe study NAME``: sets of planner configurations run on one split,
each beside the paper's number for the matching row (shared/specs/mbappe-planner.md, the paper's
Val14 tables, CLS-NR).

MBAPPE rows use the project's default preset (``mbappe.mcts.config.PRESETS["default"]``) with
only the studied option changed (``prior``, ``constraints`` or ``predictor``), and name the
predictor explicitly (``predictor=learned`` in the ablations: the paper's MBAPPE (Urban Driver)),
so a missing checkpoint is an error instead of a silent fallback. docs/study.md says what each
table means.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from mbappe.errors import MbappeError


@dataclass(frozen=True)
class PaperRow:
    """One row of a paper table (x100; None where the paper gives no value)."""

    label: str
    cr: float | None
    da: float | None
    ep: float | None
    score: float | None

    def as_dict(self) -> dict[str, Any]:
        return {"paper_row": self.label, "paper_CR": self.cr, "paper_DA": self.da, "paper_EP": self.ep,
                "paper_Score": self.score}


@dataclass(frozen=True)
class StudyConfig:
    name: str  # the run folder's name inside the study folder, and the --only key
    label: str  # what the report's row says
    planner: str  # a built-in planner name (mbappe.planning.BUILTIN_PLANNERS) or module:Class
    options: dict[str, Any] = field(default_factory=dict)
    paper: PaperRow | None = None  # the paper's CLS-NR row that matches
    paper_reactive: PaperRow | None = None  # a published CLS-R figure, where one exists

    def planner_opts(self) -> list[str]:
        """The equivalent ``--planner-opt k=v`` arguments of ``mbappe run``."""
        return [f"{k}={v}" for k, v in self.options.items()]

    def run_command(self) -> str:
        opts = "".join(f" --planner-opt {o}" for o in self.planner_opts())
        return f"mbappe run --planner {self.planner}{opts}"


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    description: str
    configs: tuple[StudyConfig, ...]
    reference: str | None = None  # config the paired differences are measured against
    paper_source: str = ""
    notes: tuple[str, ...] = ()
    # (series option, x option): the report adds a curve of the score over the x option, one line
    # per value of the series option (the anytime study: prior over time_budget_ms)
    curve: tuple[str, str] | None = None

    def config(self, name: str) -> StudyConfig:
        for config in self.configs:
            if config.name == name:
                return config
        raise MbappeError(f"study {self.name}: unknown configuration '{name}' "
                          f"(known: {', '.join(c.name for c in self.configs)})")

    def studied_options(self) -> set[str]:
        """The MBAPPE options this study varies across its MBAPPE rows (prior, constraints, predictor)."""
        rows = [c.options for c in self.configs if c.planner == "mbappe"]
        keys = set().union(*rows) if rows else set()
        return {k for k in keys if len({repr(r.get(k)) for r in rows}) > 1}

    def with_mbappe_options(self, extra: dict[str, Any]) -> Study:
        """The study with ``extra`` added to every MBAPPE row (``mbappe study --mbappe-opt``), e.g.
        ``preset=paper`` to run an ablation on the paper's literal reading; baselines are untouched.
        The option the study varies cannot be overridden (the rows would all be the same)."""
        if not extra:
            return self
        clash = sorted(set(extra) & self.studied_options())
        if clash:
            raise MbappeError(f"--mbappe-opt {clash[0]}=...: study {self.name} varies '{clash[0]}' "
                              f"across its rows; set another option")
        configs = tuple(replace(c, options={**c.options, **extra}) if c.planner == "mbappe" else c
                        for c in self.configs)
        # The description names the default preset; the report must not contradict its own rows.
        given = " ".join(f"{k}={v}" for k, v in extra.items())
        description = (f"{self.description} Run here with `--mbappe-opt {given}` on every MBAPPE row, "
                       "which overrides what this sentence says of the preset and options.")
        return replace(self, configs=configs, description=description)

    def select(self, only: str | None) -> list[StudyConfig]:
        """The configurations named by ``--only a,b`` (in the study's order), or all."""
        if not only:
            return list(self.configs)
        wanted = [part.strip() for part in only.split(",") if part.strip()]
        if not wanted:
            raise MbappeError("--only: give one or more configuration names separated by commas")
        for name in wanted:
            self.config(name)  # unknown names fail here, with the list of known ones
        return [c for c in self.configs if c.name in wanted]


SPEC = "shared/specs/mbappe-planner.md (the paper's Val14 tables, nuPlan CLS-NR)"
# Published CLS-R (reactive agents) on Val14, as issue 11 quotes them from the PDM paper; the
# MBAPPE paper itself reports CLS-NR only.
CLS_R_SOURCE = "issue 11 (nuPlan Val14 CLS-R: expert 80, IDM 77, PDM 92, as quoted from the PDM paper)"


def _default_windows() -> str:
    """The default preset's constraint windows, as the constraints ablation uses them."""
    from mbappe.mcts.config import MctsConfig

    default, paper = MctsConfig.from_options(), MctsConfig.from_options(preset="paper")
    (node_a, node_s), (root_a, root_s) = default.node_bins, default.root_bins
    (paper_a, paper_s), (paper_ra, paper_rs) = paper.node_bins, paper.root_bins
    return (f"The default preset's windows (node: +-{node_a} acceleration and +-{node_s} steering bins per "
            f"decision around the parent's action; tree: +-{root_a} / +-{root_s} around the previous "
            f"tick's action) are not the paper's (node +-{paper_a} / +-{paper_s}, tree +-{paper_ra} / "
            f"+-{paper_rs}).")


def _mbappe(name: str, label: str, paper: PaperRow | None = None, **options) -> StudyConfig:
    return StudyConfig(name, label, "mbappe", dict(options), paper)


PAPER_COMPARISON = Study(
    name="paper-comparison",
    title="Comparison with the baselines (the paper's Table 'Val14 benchmark on nuPlan')",
    description="Log replay, IDM, PDM-Closed, the learned-only planner and MBAPPE (default preset) "
                "with each predictor.",
    configs=(
        StudyConfig("log-replay", "log replay (the expert)", "log_replay", {},
                    None, PaperRow("expert (nuPlan CLS-R)", None, None, None, 80.0)),
        StudyConfig("idm", "IDM", "idm", {}, PaperRow("IDM", 12.0, 6.0, 95.0, 76.0),
                    PaperRow("IDM (nuPlan CLS-R)", None, None, None, 77.0)),
        StudyConfig("pdm-closed", "PDM-Closed", "pdm_closed", {},
                    PaperRow("PDM-Hybrid", 2.0, 0.0, 99.0, 93.0),
                    PaperRow("PDM (nuPlan CLS-R)", None, None, None, 92.0)),
        StudyConfig("learned", "learned only (the predictor's ego future)", "learned", {},
                    PaperRow("Urban Driver MA", 34.0, 26.0, 96.0, 47.0)),
        _mbappe("mbappe-constant-velocity", "MBAPPE, constant-velocity predictor", None,
                predictor="constant_velocity"),
        _mbappe("mbappe-lane-following", "MBAPPE, lane-following predictor", None,
                predictor="lane_following"),
        _mbappe("mbappe-learned", "MBAPPE, learned predictor",
                PaperRow("MBAPPE (Urban Driver)", 5.0, 2.0, 96.0, 86.0), predictor="learned"),
        _mbappe("mbappe-oracle", "MBAPPE, oracle predictor (the log's future)", None, predictor="oracle"),
    ),
    reference="idm",
    paper_source=SPEC,
    notes=(
        "PDM-Closed is compared with the paper's PDM-Hybrid row (93; PDM-Closed also scores 93 on Val14 "
        "in nuPlan, issue 11).",
        "The learned-only planner stands for the paper's Urban Driver MA row (MBAPPE is claimed to be an "
        "improvement operator over it); MBAPPE with the learned predictor for MBAPPE (Urban Driver).",
        "Paper rows with no counterpart here: MBAPPE (GameFormer) 3/2/98/90 (a stronger learned "
        "predictor; the oracle row is this project's upper bound on prediction), GameFormer Planner "
        "6/4/98/84, GC-PGP 57, PlanCNN 73. The paper's source has a commented-out Log Replay (GT) row "
        "1/1/100/95, not in its published table.",
        f"CLS-R figures (--agents reactive) come from {CLS_R_SOURCE}.",
    ),
)

PRIOR_ABLATION = Study(
    name="prior-ablation",
    title="Ablation over the prior (the paper's Table 'Ablation over the prior')",
    description="MBAPPE, default preset, learned predictor, both continuity constraints; prior "
                "none (uniform) / learned (P_l) / crafted (P_h) / both (P_h + P_l).",
    configs=(
        _mbappe("prior-none", "prior none (uniform)", PaperRow("no prior", 6.0, 4.0, 31.0, 26.0),
                predictor="learned", prior="none"),
        _mbappe("prior-learned", "prior learned (P_l)", PaperRow("learned", 11.0, 3.0, 88.0, 65.0),
                predictor="learned", prior="learned"),
        _mbappe("prior-crafted", "prior crafted (P_h)", PaperRow("crafted", 6.0, 4.0, 95.0, 82.0),
                predictor="learned", prior="crafted"),
        _mbappe("prior-both", "prior both (P_h + P_l)", PaperRow("learned + crafted", 5.0, 2.0, 96.0, 86.0),
                predictor="learned", prior="both"),
    ),
    reference="prior-both",
    paper_source=SPEC,
    notes=("The paper's order: both > crafted > learned > none.",),
)

CONSTRAINTS_ABLATION = Study(
    name="constraints-ablation",
    title="Ablation over the continuity constraints (the paper's Table 'Ablation over continuity "
          "constraints')",
    description="MBAPPE, default preset, learned predictor, prior both; constraints none / tree / "
                f"node / both. {_default_windows()}",
    configs=(
        _mbappe("constraints-none", "constraints none", PaperRow("none", 7.0, 4.0, 95.0, 79.0),
                predictor="learned", prior="both", constraints="none"),
        _mbappe("constraints-tree", "constraints tree", PaperRow("tree", 8.0, 3.0, 96.0, 82.0),
                predictor="learned", prior="both", constraints="tree"),
        _mbappe("constraints-node", "constraints node", PaperRow("node", 8.0, 2.0, 94.0, 82.0),
                predictor="learned", prior="both", constraints="node"),
        _mbappe("constraints-both", "constraints both", PaperRow("tree + node", 5.0, 2.0, 96.0, 86.0),
                predictor="learned", prior="both", constraints="both"),
    ),
    reference="constraints-both",
    paper_source=SPEC,
    notes=("The paper's order: both > node, tree > none.",),
)

ANYTIME_PRIORS = ("none", "learned", "crafted", "both")
ANYTIME_BUDGETS_MS = (5, 10, 20, 40)

ANYTIME = Study(
    name="anytime",
    title="Anytime curve per prior: the score when the search stops after 5 / 10 / 20 / 40 ms a tick",
    description="MBAPPE, default preset, learned predictor, both continuity constraints; each prior of "
                "the prior ablation under a search budget of `time_budget_ms` 5, 10, 20 and 40 (the "
                "default, 0, runs every one of its simulations: the prior ablation is that column). "
                "Where a prior pays, it pays at small budgets: it decides which children the first "
                "simulations refine.",
    configs=tuple(_mbappe(f"prior-{prior}-{budget}ms", f"prior {prior}, {budget} ms a tick", None,
                          predictor="learned", prior=prior, time_budget_ms=float(budget))
                  for prior in ANYTIME_PRIORS for budget in ANYTIME_BUDGETS_MS),
    reference=f"prior-both-{ANYTIME_BUDGETS_MS[-1]}ms",
    paper_source="the paper gives no anytime figures; its prior ablation is at a fixed simulation count",
    notes=("A time budget is not bit-reproducible: the simulations that fit in it depend on the machine "
           "and its load (the report's plan p95 column says what each configuration got). Run it on "
           "quiet cores, one worker per core, and compare configurations of one run only.",),
    curve=("prior", "time_budget_ms"),
)

STUDIES: dict[str, Study] = {s.name: s for s in (PAPER_COMPARISON, PRIOR_ABLATION, CONSTRAINTS_ABLATION,
                                                 ANYTIME)}


def get_study(name: str) -> Study:
    try:
        return STUDIES[name]
    except KeyError:
        raise MbappeError(f"unknown study '{name}' (known: {', '.join(STUDIES)})") from None


def check_config(config: StudyConfig, preflight: bool = True):
    """Build the configuration's planner (and run its ``preflight()``: MBAPPE loads its predictor
    there), so a planner that is not registered or an option it refuses fails before anything
    runs. Returns the planner."""
    from mbappe.planning import make_planner, preflight_planner

    try:
        planner = make_planner(config.planner, dict(config.options))
        if preflight:
            preflight_planner(planner)
    except MbappeError as exc:
        raise MbappeError(f"configuration '{config.name}': {exc}") from exc
    return planner
