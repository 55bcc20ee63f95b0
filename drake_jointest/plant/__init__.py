"""Elastic-joint robot models in MultibodyPlant, and the rigid load-side plant for estimators."""
