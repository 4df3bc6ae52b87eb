"""The particle filter, for any state-space model (as ``particles``' SMC is).

models.py      state-space models: each declares its distributions (the growth model of §5.1)
filter.py      sequential importance resampling, one ``step()`` per observation
weights.py     importance weights in the log domain, the effective sample size
resampling.py  the schemes by name and the policy deciding when to resample
moves.py       the move steps after sampling: PCSA, GFA, resample-move
"""
