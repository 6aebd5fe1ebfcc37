"""Study tools over recordings and traces: replay, simulated participants, parameter tuning,
reports and offline analysis of videos.
"""
