"""Sub-commands of the ``slim`` CLI, one module per family."""
