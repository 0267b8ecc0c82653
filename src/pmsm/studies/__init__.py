"""Studies: study files, the resumable store, schedulers, results, analyses, tuning and the bound."""
