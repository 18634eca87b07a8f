"""The base and configuration layers (0-1): the Gen3's joint facts (`gen3`), the package's
root error (`errors`), where its files are (`paths`), YAML typed as rcl types it
(`params_yaml`), exit codes (`process_status`), and the config classes with their one
description of every node parameter (`config`). Imports nothing of the package above it."""
