"""The reference agents, one file per algorithm (CleanRL style): run one as
``python agents/<name>.py``; import one from a checkout as ``from agents import hysac`` (its
``Args``, networks, update equations and ``train``). What they share is ``nonprehensile_rl``."""
