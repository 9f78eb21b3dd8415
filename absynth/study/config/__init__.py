"""Files into typed values, checked: the schema, sweep and experiment files, their
sections, and the rows a sweep runs (see ``absynth.study``)."""
