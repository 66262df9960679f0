"""Table 1's pipeline, which ``benchmarks/table1.py`` drives: ``protocol`` (the task, budgets and
episodes), ``evaluations`` (the learned rows: training and final-model evaluations), ``references``
(the pusher's and the planner's rows), ``summary`` (intervals and paired tests), ``report``
(markdown) and ``ledger`` (merged under a lock)."""
