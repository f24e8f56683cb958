"""Benchmarks behind ``tgld bench NAME``: one module per NAME with ``HELP``, ``register(parser)`` and ``run(args)``."""
