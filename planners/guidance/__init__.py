"""Training-free guidance of the diffusion model: energies (in metres), DPS for the adversary, DAPSE for the ego.

Energies are pure torch functions of trajectories in metres (ego frame); samplers work on the model's
normalised x0 and convert with traj_from_model, so gradients flow through the affine map.
"""
