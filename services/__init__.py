"""Zenoh services of *formation*: thin adapters over :mod:`formation_lib`."""
