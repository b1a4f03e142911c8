"""The operations of layertm: request -> result functions shared by the CLI and the HTTP service.

Both front ends stand on this package and neither imports the other:

* ``service.commands`` (the ``layertm`` CLI) reads arguments and files, prints tables or JSON and
  turns errors into exit codes;
* ``service.routes`` (the HTTP service) validates request bodies, runs the work in a thread and
  turns errors into problem answers.

An operation takes a built ``tm_core.Stack`` and plain values and returns the JSON document (plain
lists and numbers, the same for ``layertm ... --json`` and the HTTP answer) or the bytes of a
file. Every default the two front ends share (model names, Monte Carlo samples and seed, the
largest polar angle, the number of exported lobes) is defined once, in :mod:`.defaults`.

Modules
-------
defaults      model names and shared defaults
encoding      NumPy -> plain JSON values (``jsonable``, ``number``)
stacks        a validated stack spec -> ``tm_core.Stack`` checked for a model
lobes         the lobe mixture per incident angle
albedo        directional albedo (analytic models or the Monte Carlo reference)
brdf          BRDF values for one incident and many outgoing directions
convert       USD / MaterialX export of stacks
preview       the preview sphere picture (PNG)
plot          the lobe-slice and albedo plots (PNG)
presets       the conductor presets
stack_schema  the JSON Schema of a stack file
"""
