"""MCAP logs: written by the recorder and the batch engine, read back by every command."""
