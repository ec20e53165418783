"""The sampling MPC: candidate rollouts, cost terms, the expected-cost decision."""

from crowdjax.mpc.candidates import Candidates, candidate_rollouts
from crowdjax.mpc.costs import consistency_cost, danger_cost, goal_cost, personal_space_cost
from crowdjax.mpc.plan import CostTerms, Plan, expected_costs, plan, total_cost
from crowdjax.mpc.released import (
    ReleasedCostTerms,
    ReleasedPlan,
    ReleasedWeights,
    prediction_velocities,
    released_candidates,
    released_cost_terms,
    released_plan,
)

__all__ = [
    "Candidates",
    "CostTerms",
    "Plan",
    "candidate_rollouts",
    "consistency_cost",
    "danger_cost",
    "expected_costs",
    "goal_cost",
    "personal_space_cost",
    "plan",
    "total_cost",
    "ReleasedCostTerms",
    "ReleasedPlan",
    "ReleasedWeights",
    "prediction_velocities",
    "released_candidates",
    "released_cost_terms",
    "released_plan",
]
