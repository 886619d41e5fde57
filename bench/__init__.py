"""Benchmarks: each prints a table and writes JSON under bench/results/ naming the device."""
