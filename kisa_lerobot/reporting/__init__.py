"""``kisa-report``'s parts: what is shown (``collect``), the inline plots and thumbnails
(``figures``), the self-contained HTML page (``page``) and the report of a dataset (``build``)."""
