"""What a run leaves: the record of every signal, the summary, the comparison of rules,
the trace and the figures."""
