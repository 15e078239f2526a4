"""qshaping: Q-shaping for TD3 (heuristic Q values from an LLM or a person)."""

__version__ = "0.1.0"
