"""analysis/: coverage–density theory, K* per budget, fitted constants and plots.

It reads results only (plain records and arrays) and imports no project package but core/.
"""
