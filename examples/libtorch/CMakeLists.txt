# The LibTorch runtime example (issue 13): being written.
