"""Research code: the paper's §5 simulation protocol, ground-truth evaluation, baselines, benchmark scenes.

The product (everything outside this subpackage) imports nothing from here; scripts/ and tests/ do.
"""
