"""Recording format of hill_rig_ros (``hill-rig-trial/1``, docs/recording-format.md):
write and read trials (NAME.csv + NAME.json) and datasets (directories of trials).

Pure Python/numpy; no ROS import.
"""

from .recording import (COLUMN_UNITS, FORMAT, HIDDEN_KEYS, REQUIRED_COLUMNS, STATE_COLUMNS,
                        Trial, columns_from_result, meta_from_result, read_dataset,
                        read_trial, write_trial)

__all__ = ["FORMAT", "COLUMN_UNITS", "REQUIRED_COLUMNS", "STATE_COLUMNS", "HIDDEN_KEYS",
           "Trial", "write_trial", "read_trial", "read_dataset",
           "columns_from_result", "meta_from_result"]
