"""Visualisation: rerun recordings and matplotlib reports."""
