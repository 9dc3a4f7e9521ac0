"""Predictors of the other agents' futures (and the ego's, for the learned prior P_l)."""

from mbappe.predictors.base import BUILTIN_PREDICTORS, Prediction, Predictor, make_predictor
from mbappe.predictors.ego_prior import ego_prior_action

__all__ = ["BUILTIN_PREDICTORS", "Prediction", "Predictor", "ego_prior_action", "make_predictor"]
