"""Shipped run configurations (YAML); see configs/*.yaml."""
