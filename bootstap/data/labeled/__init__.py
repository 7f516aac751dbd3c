"""Labeled and synthetic clips: the built-in generator, real textures under known camera motion, Kubric and TAP-Vid."""
