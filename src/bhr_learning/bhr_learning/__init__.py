"""Motor babbling and self-exploration, the experience recorder, datasets from bags, and the learners.

The learners are k-means with the silhouette, SOM, LVQ and PONNET.
"""
