"""Driving data recorded from SUMO, sliced into model samples with the closed loop's observation builder."""
