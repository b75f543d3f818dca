"""The preset model files (``load_model("paper2021")``, ``vbi-bayes simulate paper2021``):
package data, read with `importlib.resources` by `vbi_bayes.config.files`, so that an
installed package has them wherever it is installed."""
