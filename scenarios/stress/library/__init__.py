"""Shipped stress scenario files (package data): `<name>.toml`, loaded by scenarios.stress.spec."""
