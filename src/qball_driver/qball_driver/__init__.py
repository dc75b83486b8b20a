"""Qball-X4 bridge of uav_tactics: NatNet, Gumstix link, simulator and emulators."""
