# The Python module (issue 12): being written.
