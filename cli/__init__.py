"""The ``augkit`` command line (click). Heavy imports live inside each command's body."""
