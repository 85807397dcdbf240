"""Simulate a robot or the weapon from a config: build the model, integrate it, measure it."""
