"""The road network of the territory: medial-axis skeleton, its time weights, candidate
routes."""
