"""Motor babbling and self-exploration, the experience recorder, datasets from bags, and the learners (k-means/silhouette, SOM, LVQ, PONNET)."""
