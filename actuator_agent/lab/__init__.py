"""Offline thesis tools on the simulated set: closed-loop runs, gain tuning, the Table 3.1 experiment.

The only part of :mod:`actuator_agent` that needs :mod:`sim`.
"""
