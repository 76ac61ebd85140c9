"""Code generation: the model's C in ``generated/`` (:mod:`.sources`), compilation with pinned
flags and a content-hash cache (:mod:`.build`), and the compiled closed loop called back from
Python over batches of scenarios (:mod:`.loop`)."""
