"""Images in: EXIF, ground control lists, features and matches with pycolmap, and the project folder that
`mmsba block-ba` adjusts (`mmsba images-to-project`)."""
