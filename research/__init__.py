"""Research beside the method: what this project measured around MAPS, not MAPS itself.

    python -m research.train ...        # train.py with the research switches (levers, diagnostics,
                                        # imitation, other scenario files): research/train.py
    python -m research.experiments ...  # the sweeps over seeds and the doc tables (research/tables.py)
    python -m research.analyses ...     # the paper's analyses (§5.2, §3.5.2) over seeds

Imports go one way: research imports the six card modules (maps, ppo, env, scenarios, evaluate,
train; train.py's plumbing too) and tools/, never the other way round.
"""
