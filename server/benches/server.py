"""``tgld bench server``: the live-server bench of ``server.bench_server``."""

from server.bench_server import HELP, register, run, run_bench

__all__ = ["HELP", "register", "run", "run_bench"]
