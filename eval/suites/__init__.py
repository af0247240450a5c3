"""Benchmark suites behind one interface (see base.py)."""

from eval.suites.base import SUITES, Expert, Observation, RenderConfig, Suite, SuiteProtocol, TaskEnv, get_suite, register_suite

__all__ = ["SUITES", "Expert", "Observation", "RenderConfig", "Suite", "SuiteProtocol", "TaskEnv", "get_suite", "register_suite"]
