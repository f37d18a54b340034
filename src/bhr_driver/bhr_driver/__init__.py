"""Dynamixel Protocol 1.0 driver, simulated AX-12A chain and robot model for the Bioloid humanoid."""
