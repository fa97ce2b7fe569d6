"""Missions: the validated mission file model."""
