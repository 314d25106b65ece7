"""Work faster than real time: batch runs and comparisons (`batch`, `batch_jobs`), study
designs (`design`), sweeps (`sweep`) and optuna calibrations (`calibrate`) on a private TLS
Dask cluster (`cluster`, `cluster_guard`), and studies as server jobs (`study_jobs`). Dask and
optuna come with the `studies` extra."""
