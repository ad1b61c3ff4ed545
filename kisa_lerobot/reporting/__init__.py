"""``kisa-report``'s parts: what is shown (``collect``), the inline plots and thumbnails
(``figures``) and the self-contained HTML page (``page``)."""
