"""The diffusion traffic model: scene encoder, DiT and SSDS decoders, VP SDE, DPM-Solver++."""
