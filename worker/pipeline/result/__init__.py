"""The result document `monoshot.result/1`: its schema, the builder of each shot and the one reader."""
