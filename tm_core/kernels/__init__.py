"""Single-scattering kernels and their tables: the GGX microfacet distribution (``ggx``), Fresnel
equations (``fresnel``), the Henyey-Greenstein phase function (``hg``), the counter-based hash
of the random numbers (``rng``), and the packaged microfacet albedo tables (``tables`` for the
lookups, ``table_grid`` for their grids and storage format, read from ``data/``; built by
``scripts/make_tables.py`` with the quadratures of ``scripts/quadrature.py``). Every layered model
stands on these; their conventions: docs/kernels.md.
"""
