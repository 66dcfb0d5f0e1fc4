"""The application: the ``swarmpid`` command line and its commands, the demo, the paper's
scenarios and scenario files."""
