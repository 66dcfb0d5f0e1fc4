"""Sub-commands of the ``swarmpid`` CLI, one module each."""
