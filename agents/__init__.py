"""Active viewpoint selection: environment, agents, evaluation, logging and the command line."""
