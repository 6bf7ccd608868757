# guides-pl model zoo. Schema: model_zoo/README.md; validated by guides_pl.zoo.manifest.
schema_version: 1
entries: []
