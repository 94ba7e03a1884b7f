"""Reference plants and scenarios shipped with cpsmc; the paper's example first.

``paper_example.toml`` is the simulation study of Zhang et al. (2019), Sec. IV.
"""
