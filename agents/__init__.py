"""Imitation agents and calibration baselines, one shared policy for all vehicles."""

from agents.baselines import BASELINES, ConstantVelocityPolicy, ExpertPolicy, RandomPolicy

__all__ = ["BASELINES", "ConstantVelocityPolicy", "ExpertPolicy", "RandomPolicy"]
