"""Decentralised MPC of uav_tactics: formation, encirclement and smooth switching."""
