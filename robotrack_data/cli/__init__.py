"""The ``rtd`` command line: thin click commands over the library (parse, call, report)."""
