"""Thin CLI commands: parse options, call the pipeline, print results. Heavy imports stay inside."""
