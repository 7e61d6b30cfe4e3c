"""The paper's simulation study (``mavctl paper``), its figures and report, and the tuning
protocol (``mavctl tune``) whose result ships as ``tuned.json``."""
