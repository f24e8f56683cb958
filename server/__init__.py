"""The imperative shell around ``tgld``: CLI, FastAPI app, database, session runtime."""
