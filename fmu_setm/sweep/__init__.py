"""Sweeps and Monte Carlo runs of the full co-simulation on Dask (`fmu-setm sweep`).

grid    the points: `--set KEY=...` axes crossed or zipped, seeds, each point a scenario
        validated before anything runs, keyed by the hash of its resolved scenario
task    one point run on a worker (api.run), returned as one row of headline numbers
worker  the plugin every worker gets (SIGINT ignored, no teardown at exit)
store   the folder: runs.jsonl journal, runs.parquet and runs.csv, sweep.json
runner  the sweep: LocalCluster (one single-threaded process per core) or a running
        cluster by address; resume, failed rows, Ctrl-C
report  per grid point over seeds: worst, median, best; heat maps or line plots (PNG)
bench   throughput with 1 worker and with every core, per-task overhead
pareto  `fmu-setm compare --pareto`: each trigger rule over its thresholds as one grid,
        frames sent against the RMS error after settling (pareto.csv, pareto.png)

Needs the optional extra `pip install "fmu-setm[sweep]"` (dask[distributed], pyarrow);
grid and task import neither, so validating a sweep works without them.
"""
