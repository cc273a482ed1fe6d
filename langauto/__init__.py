"""LangAuto on SUMO: routes, instructions, expert, closed-loop runner, metrics, data, reports."""
