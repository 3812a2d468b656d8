"""Spatial (person-specific) motion style, THESIS-NOTES §F / thesis ch. 4."""
