"""The CLI's commands, one module per command, on the top floor: each turns parsed options into
calls to the libraries below and prints what a user reads. Nothing below this package imports it
(tests/test_layers.py)."""
