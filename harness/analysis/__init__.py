"""Analysis of traces: step-response scores, AC fits and events, PI tuning in closed form."""
