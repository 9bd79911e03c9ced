"""Simulation: renderers with ground truth, the conveyor plant, and the emulated MCU."""
