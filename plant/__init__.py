"""wheelleg plant: the simulated robot and world, reachable only through CAN frames.

Imports `hal` (protocol codecs, config reader) but never `firmware` or `tools`.
"""
