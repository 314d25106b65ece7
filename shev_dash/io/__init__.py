"""What a run leaves: the run history (`store`), the journal and its CSV, Parquet and MF4
exports, written atomically (`export`), reports (`report`, the `report` extra), and the cycle
library a client may name (`library`)."""
