"""One-off diagnoses of particular runs and design choices: each file's first line names the question it answered."""
