"""Console sub-commands of the runtime: ``mrest run`` and ``mrest bench``."""
