"""Closed-loop verification of profiles (judge, tightening, branch and bound) and
qualification of the skeleton's edges and turns."""
