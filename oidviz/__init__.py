"""oidviz: optimal identification of feedback controllers (Faruque et al. 2018)."""

__version__ = "0.1.0"
