"""semcli: semantic elevation maps from recorded RGB-D sessions."""

__version__ = "0.1.0"
