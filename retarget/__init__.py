"""Retargeting of the physics character's motion onto user rigs."""
