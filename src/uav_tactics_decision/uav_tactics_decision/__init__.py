"""Tactic decision of uav_tactics: fuzzy controller, fuzzy Q-learning, target packets."""
