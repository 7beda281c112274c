"""Example panda bench controller plugin (see pd.py)."""
