"""Road geometry: network generators, the network cache and LaneMap."""
