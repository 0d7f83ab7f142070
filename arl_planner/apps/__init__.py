"""The applications: the arl command line, arl stack, training, evaluation, reproduction."""
