"""Experiments: the sweep and search engine over any task, one module per concern.

- `config`: what a sweep and a search are (`Cell`, `SweepConfig`, `SearchConfig`);
- `task_protocols`: each kind of task's default sweep, search, ablations and file names
  (a `Task` describes the environment alone);
- `protocols`: the configurations built from them, the recorded choices, what `mixioc fit`
  starts from;
- `fitting`: from demonstrations and a task to a model, the system chosen in one place
  (`mixioc fit` and the blocks alike), and the order a fit's settings are resolved in;
- `blocks`: fitting and scoring one block (the cells of one N);
- `dynamics_table`: the dynamic network's errors (the paper's Fig. 2a);
- `sweep`: the resumable sweep loop and its files;
- `report`: summaries and markdown tables;
- `search`: the hyper-parameter search;
- `executors` (where blocks run), `records` (tables written atomically), `paired` (paired
  comparisons over seeds), `plots` (figures).
"""
