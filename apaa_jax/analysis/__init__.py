"""Where results lie, results of runs read into curves, their statistics, figures, reports, the answer's protocol."""
