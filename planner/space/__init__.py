"""Where the vehicle may be: the E-zone territory (DESIGN §4.1–§4.2) and exact clearance."""
