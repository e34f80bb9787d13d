"""Run logs: the MCAP schema and writer, readers, the Rerun conversion and run reports."""
