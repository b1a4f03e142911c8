"""Single-scattering kernels and their tables: the GGX microfacet distribution (``ggx``), Fresnel
equations (``fresnel``), the Henyey-Greenstein phase function (``hg``), and the packaged
microfacet albedo tables (``tables``, read from ``data/``) built by ``scripts/make_tables.py``
with the reference quadratures of ``quadrature``. Every layered model stands on these.
"""
