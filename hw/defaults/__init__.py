"""Shipped default configuration files of the hardware layer (package data)."""
