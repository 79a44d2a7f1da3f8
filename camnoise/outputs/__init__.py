"""What results become: reports, camera-profile exports, comparisons, repeatability."""
