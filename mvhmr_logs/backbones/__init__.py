"""Single-view backbones behind one interface (``base.Backbone``), picked by name by ``factory.make_backbone``
(each model module's ``build(spec: spec.BackboneSpec)``).

Layout follows 4D-Humans' ``hmr2/models``: ``vit`` (the image encoder),
``components/`` (the transformer decoder, TokenHMR's token classifier and VQ
decoder), ``heads/`` (the three SMPL heads), one module per model (``hmr2``,
``camerahmr``, ``tokenhmr``; shared parts in ``hmr_family``), ``hrnet`` +
``fl_net`` (CameraHMR's FoV estimator), ``crops`` and ``cameras`` (exactly as the
originals), ``checkpoint`` (safe, strict loading). ``blazepose_fit`` (its
starting point in ``blazepose_start``) and ``params`` are the embedded fit and the
explicit-parameters state. Importing this package loads nothing.
"""
