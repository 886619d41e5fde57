"""core/: what every package may use, importing no other project package.

The workspace P and its unit coordinates, the evaluation regions and their keys, anchor
layouts, success-rate statistics, the CUDA-graph helper and the Method record.
"""
